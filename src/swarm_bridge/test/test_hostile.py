"""Fault injection on loopback (issue 17): no hostile or broken peer silences a listed one.

Each attack runs while ucla's site publishes at 50 Hz to uc; the legit link must keep above
45 matrices/s during it (the figure is printed, ``-s``). The attackers run in a process of
their own (``attackers.py``), so that they compete with the bridge for the CPU, not its GIL.
"""

from __future__ import annotations

from collections.abc import Iterator
import contextlib
import logging
import pathlib
import random
import struct
import subprocess
import sys
import threading
import time
from types import SimpleNamespace

from fake_peer import FakePeer
from link_helpers import Collector, connected, engine, snap
import pytest
from states import make_states
from swarm_bridge import protocol
from swarm_bridge.errors import LinkClosed
from swarm_bridge.link import LinkEngine
from swarm_msgs_py import cdr
from swarm_testing.waiting import wait_for

RATE_HZ = 50.0
MIN_RATE_HZ = 45.0
WINDOW_S = 2.5
ATTACKERS = pathlib.Path(__file__).with_name('attackers.py')


class Source:
    """Submit ucla's matrices to ``link`` at 50 Hz on a fixed schedule (late ones catch up)."""

    def __init__(self, link: LinkEngine) -> None:
        self.link = link
        self.published = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name='source-50hz')

    def _run(self) -> None:
        start = time.monotonic()
        while not self._stop.wait(max(0.0, start + self.published / RATE_HZ
                                      - time.monotonic())):
            self.link.submit(make_states('ucla', self.published, stamp_ns=time.time_ns()),
                             time.time_ns())
            self.published += 1

    def __enter__(self) -> Source:
        self._thread.start()
        return self

    def __exit__(self, *_: object) -> None:
        self._stop.set()
        self._thread.join(5)


@contextlib.contextmanager
def legit_link(certs, **server_overrides) -> Iterator[SimpleNamespace]:
    """Uc listening for ucla alone; ucla dialling it and publishing at 50 Hz."""
    with engine('uc', ['ucla'], certs['uc'], listen=True, **server_overrides) as (
            server, at_server), \
            engine('ucla', [f'uc@127.0.0.1:{server.bound_port}'], certs['ucla']) as (
                client, _), Source(client) as source:
        wait_for(lambda: len(at_server.items) >= 10, 10, 'the legit link carrying matrices')
        yield SimpleNamespace(server=server, at_server=at_server, client=client, source=source)


def rate_hz(collector: Collector, seconds: float = WINDOW_S) -> float:
    """Matrices per second received by ``collector`` over the next ``seconds``."""
    start_ns = time.time_ns()
    wait_for(lambda: time.time_ns() >= start_ns + seconds * 1e9, seconds + 5,
             'the end of the measurement window')
    end_ns = time.time_ns()
    count = sum(start_ns <= item.recv_ns < end_ns for item in list(collector.items))
    return count / seconds


@contextlib.contextmanager
def attacker(*args: str) -> Iterator[dict]:
    """Run ``attackers.py args`` until the block ends; yield a dict given its 'connections'."""
    result: dict = {}
    process = subprocess.Popen([sys.executable, str(ATTACKERS), *args], text=True,
                               stdout=subprocess.PIPE)
    try:
        assert process.stdout is not None
        assert process.stdout.readline().strip() == 'ready'
        yield result
    finally:
        process.terminate()
        output, _ = process.communicate(timeout=10)
        result['connections'] = int(output.split()[-1]) if output.strip() else 0


@pytest.fixture
def thread_failures(monkeypatch) -> list:
    """Every exception that escapes a thread during the test."""
    failures: list = []
    monkeypatch.setattr(threading, 'excepthook', failures.append)
    return failures


def _refusals(link: LinkEngine, text: str) -> int:
    return sum(count for cause, count in link.failures.counts.items() if text in cause)


def _lines(caplog, text: str) -> int:
    return sum(text in record.getMessage() for record in caplog.records)


def _big_state_with_repeated_ids(count: int = 23_800) -> bytes:
    """Return a ~1 MiB STATE frame whose matrix repeats one id (its last is its first)."""
    payload = bytearray(cdr.serialize(make_states('ucla', count=count)))
    layout = cdr.layout(bytes(payload))
    struct.pack_into('<i', payload, layout.ids_offset + 4 * (count - 1), 100)
    return protocol.encode_state(0, 0, 0, bytes(payload))


def test_state_frames_before_the_hello_are_refused_unread(certs, tmp_path, caplog,
                                                          monkeypatch):
    # Sixteen TLS connections with a valid certificate of an unlisted site, each sending a
    # 1 MiB STATE frame of 23,800 robots (one id repeated) before any HELLO, reopened as soon
    # as closed. Checking that matrix took 8-20 s (ids.count per id): it must not be decoded.
    caplog.set_level(logging.INFO, logger='swarm_bridge.link')
    checked_sizes: list[int] = []
    check = cdr.check
    monkeypatch.setattr(cdr, 'check',
                        lambda payload: checked_sizes.append(len(payload)) or check(payload))
    frame = tmp_path / 'state.bin'
    frame.write_bytes(_big_state_with_repeated_ids())
    files = certs['sceaux']
    cause = 'STATE frame before the handshake (expected HELLO): not decoded'
    with legit_link(certs) as link, attacker(
            'frame', str(link.server.bound_port), '--connections', '16', '--frame',
            str(frame), '--ca', files.ca, '--cert', files.cert, '--key', files.key) as attack:
        wait_for(lambda: _refusals(link.server, cause) >= 10, 10, 'the attack under way')
        during = rate_hz(link.at_server)
        refused = _refusals(link.server, cause)
    print(f'\n1 MiB STATE before HELLO, 16 TLS connections: legit link {during:.1f} '
          f'matrices/s, {refused} frames refused unread ({attack["connections"]} connections)')
    assert during > MIN_RATE_HZ
    assert max(checked_sizes) < 10_000  # Only the legit link's matrices were ever checked.
    assert _lines(caplog, cause) == 1  # The first; the others counted (one line per 10 s).


def test_a_flood_of_silent_connections_leaves_the_link_its_rate(certs, caplog):
    # 100 plain TCP connections that send nothing, reopened as soon as closed, from the
    # legit peer's own address: they only ever push out each other.
    caplog.set_level(logging.INFO, logger='swarm_bridge.link')
    with legit_link(certs) as link, attacker('flood', str(link.server.bound_port)) as attack:
        wait_for(lambda: sum(link.server.failures.counts.values()) >= 200, 10,
                 'the flood under way')
        during = rate_hz(link.at_server)
        refused = sum(link.server.failures.counts.values())
    print(f'\nflood of 100 silent connections: legit link {during:.1f} matrices/s, '
          f'{refused} connections refused ({attack["connections"]} opened)')
    assert during > MIN_RATE_HZ
    assert _lines(caplog, 'pushed out unheard') == 1
    # Once 7.7 MB of log in 30 s: one line per connection. Now a line per cause, not per
    # connection (the causes seen, plus at most one reminder each within the window).
    assert len(caplog.records) < 20, [r.getMessage() for r in caplog.records]


def reconnect_times(server: LinkEngine, at_server: Collector, client_certs,
                    restarts: int) -> list[float]:
    """Restart a client bridge of ucla ``restarts`` times; return each time to link up, s."""
    times = []
    for restart in range(restarts):
        started = time.monotonic()
        with engine('ucla', [f'uc@127.0.0.1:{server.bound_port}'], client_certs) as (
                client, _):
            wait_for(lambda: connected(client, 'uc') and connected(server, 'ucla'), 10,
                     f'link {restart + 1} up during the flood')
            times.append(time.monotonic() - started)
            received = len(at_server.items)
            client.submit(make_states('ucla', restart), time.time_ns())
            wait_for(lambda: len(at_server.items) > received, 5, 'a matrix across')
        wait_for(lambda: not connected(server, 'ucla'), 5, 'the link closed')
    return times


@pytest.mark.parametrize('attack', [
    ('flood',),  # 100 silent connections, reopened as soon as closed
    ('burst', '--connections', '16', '--every-s', '0.05'),  # once delayed it by 2.7 s
], ids=['flood', 'burst'])
def test_a_listed_peer_reconnects_during_a_connection_flood(certs, attack):
    with engine('uc', ['ucla'], certs['uc'], listen=True) as (server, at_server), \
            attacker(attack[0], str(server.bound_port), *attack[1:]):
        wait_for(lambda: sum(server.failures.counts.values()) >= 100, 10,
                 'the flood under way')
        times = reconnect_times(server, at_server, certs['ucla'], 3)
    print(f'\nreconnection during a {attack[0]} of silent connections: '
          f'{", ".join(f"{t:.3f}" for t in times)} s (target 1 s)')
    # Each restart linked and carried a matrix (above); on a loaded machine a restart's link
    # may also drop and come back (a handshake timed out), so connects counts at least three.
    assert snap(server, 'ucla').connects >= 3


def test_a_second_endpoint_with_the_sites_key_is_refused_and_counted(
        certs, caplog, thread_failures):
    caplog.set_level(logging.INFO, logger='swarm_bridge.link')
    with legit_link(certs) as link, engine(
            'ucla', [f'uc@127.0.0.1:{link.server.bound_port}'], certs['ucla']) as (impostor, _):
        wait_for(lambda: snap(link.server, 'ucla').refused_claims >= 3, 10,
                 'three claims refused')
        during = rate_hz(link.at_server)
        refused = snap(link.server, 'ucla').refused_claims
        assert not connected(impostor, 'uc')
    print(f"\nsecond endpoint with ucla's key: legit link {during:.1f} matrices/s, "
          f'{refused} claims refused')
    assert during > MIN_RATE_HZ
    stats = snap(link.server, 'ucla')
    assert stats.connects == 1 and stats.lost == 0  # Never taken over.
    assert _lines(caplog, 'connection refused: protocol error: site ucla already has a healthy '
                  'link') == 1
    assert thread_failures == []  # Once, a replaced connection's NaN clock offset raised.


def _random_frame(rng: random.Random, valid: bytes) -> bytes:
    """Return a frame a broken or hostile peer might send once linked."""
    choice = rng.random()
    if choice < 0.15:
        return rng.randbytes(rng.randint(1, 40))  # Not even a frame.
    if choice < 0.45:
        payload = bytearray(valid)
        for _ in range(rng.randint(1, 3)):
            payload[rng.randrange(len(payload))] = rng.randrange(256)
        if rng.random() < 0.3:
            payload = payload[:rng.randrange(len(payload))]
        return protocol.encode_state(rng.getrandbits(64), rng.getrandbits(63),
                                     -rng.getrandbits(63), bytes(payload))
    if choice < 0.6:  # A valid matrix, with any sequence number and times.
        return protocol.encode_state(rng.getrandbits(64), rng.getrandbits(63) - 2**62,
                                     rng.getrandbits(63) - 2**62, valid)
    kind = rng.randrange(9)
    body = rng.randbytes(rng.choice((0, 4, 12, 28, rng.randint(0, 40))))
    return (protocol.PREFIX.pack(protocol.HEAD.size + len(body))
            + protocol.HEAD.pack(protocol.PROTOCOL_VERSION, kind) + body)


def _linked_peer(port: int) -> FakePeer:
    """Dial as ucla until accepted (the last connection may still look healthy)."""
    found: list[FakePeer] = []

    def attempt() -> bool:
        with contextlib.suppress(LinkClosed, OSError):
            found.append(FakePeer(port))
        return bool(found)

    wait_for(attempt, 10, 'a fake ucla accepted')
    wait_for(found[0].ready.is_set, 5, 'READY from the bridge')
    return found[0]


def test_no_input_raises_in_a_bridge_thread(thread_failures):
    # Random frames after an accepted hello (plain TCP): each ends the link with a bye or
    # is taken; no thread of the bridge may die of one.
    rng = random.Random(17)
    valid = cdr.serialize(make_states('ucla'))
    with engine('uc', ['ucla'], None, listen=True) as (server, at_server):
        peer = _linked_peer(server.bound_port)
        links = 1
        for _ in range(400):
            peer.send(_random_frame(rng, valid))
            if not peer.probe():  # Refused: the bridge closed the link.
                peer.close()
                peer = _linked_peer(server.bound_port)
                links += 1
        peer.close()
        received = len(at_server.items)
        peer = _linked_peer(server.bound_port)  # And the bridge still serves.
        peer.send_state(0, valid)
        wait_for(lambda: len(at_server.items) > received, 5, 'a matrix after the fuzzing')
        peer.close()
    print(f'\n400 random frames over {links} links: {received} matrices taken')
    assert links > 20 and thread_failures == []
