"""The impairment tool: validated settings, and a real relay between two namespaces (root)."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest
from swarm_testing.impair import _parse_command, ImpairError, Impairment, NetnsPair, TunRelay

ECHO_SERVER = """
import socket, sys
s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
s.bind((sys.argv[1], 9999))
print('ready', flush=True)
while True:
    data, address = s.recvfrom(2048)
    s.sendto(data, address)
"""

PROBE = """
import json, socket, sys, time
s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
s.settimeout(float(sys.argv[3]))
rtts = []
for i in range(int(sys.argv[2])):
    start = time.monotonic()
    s.sendto(b'%d' % i, (sys.argv[1], 9999))
    try:
        while s.recv(2048) != b'%d' % i:
            pass
        rtts.append(time.monotonic() - start)
    except socket.timeout:
        pass
print(json.dumps(rtts))
"""


@pytest.mark.parametrize('fields, expected', [
    ({'delay_s': -0.1}, 'delay_s -0.1 is outside'),
    ({'jitter_s': 11.0}, 'jitter_s 11.0 is outside'),
    ({'loss': 1.5}, 'loss 1.5 is outside'),
])
def test_bad_impairments_are_named(fields, expected):
    with pytest.raises(ImpairError, match=expected):
        Impairment(**fields)


def test_command_lines():
    assert _parse_command('delay_ms=30 jitter_ms=5 loss=0.01 cut=on') == {
        'delay_s': 0.03, 'jitter_s': 0.005, 'loss': 0.01, 'cut': True}
    with pytest.raises(ImpairError, match='unknown key'):
        _parse_command('rate=5')
    with pytest.raises(ImpairError, match='not a number'):
        _parse_command('delay_ms=fast')
    with pytest.raises(ImpairError, match='cut must be on or off'):
        _parse_command('cut=yes')


@pytest.fixture
def relay():
    pair = NetnsPair().create()
    tun = None
    server = None
    try:
        tun = TunRelay(pair.ns_a, pair.ns_b, impairment=Impairment(delay_s=0.02), seed=1)
        tun.start()
        server = subprocess.Popen(
            [*pair.exec_prefix(pair.ns_b), sys.executable, '-c', ECHO_SERVER, tun.addr_b],
            stdout=subprocess.PIPE, text=True)
        assert server.stdout is not None and server.stdout.readline().strip() == 'ready'
        yield pair, tun
    finally:
        if server is not None:
            server.kill()
            server.wait(timeout=10)
        if tun is not None:
            tun.stop()
        pair.delete()


def _probe(pair: NetnsPair, tun: TunRelay, count: int, timeout_s: float) -> list[float]:
    result = subprocess.run(
        [*pair.exec_prefix(pair.ns_a), sys.executable, '-c', PROBE, tun.addr_b, str(count),
         str(timeout_s)], capture_output=True, text=True, timeout=60, check=True)
    return json.loads(result.stdout)


@pytest.mark.root
def test_relay_delays_drops_and_cuts(relay):
    pair, tun = relay
    rtts = sorted(_probe(pair, tun, 20, 1.0))
    assert len(rtts) == 20
    assert 0.039 < rtts[0] and rtts[10] < 0.5  # 20 ms each way; the bound is only a sanity.
    tun.configure(direction='a_to_b', delay_s=0.05)
    rtts = sorted(_probe(pair, tun, 10, 1.0))
    assert 0.069 < rtts[0] and rtts[5] < 0.5
    tun.configure(loss=1.0)
    assert _probe(pair, tun, 3, 0.3) == []
    tun.configure(loss=0.0)
    tun.cut()
    assert _probe(pair, tun, 3, 0.3) == []
    tun.cut(False)
    assert len(_probe(pair, tun, 3, 1.0)) == 3
    stats = tun.stats()
    assert stats['a_to_b'].lost == 3 and stats['a_to_b'].cut == 3


@pytest.mark.root
def test_impair_command_changes_the_path_live():
    process = subprocess.Popen(
        [sys.executable, '-m', 'swarm_testing.impair', '--create', '--delay-ms', '20'],
        stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        assert process.stdout is not None and process.stdin is not None
        assert process.stdout.readline().startswith('ready ')
        process.stdin.write('delay_ms=40 cut=on\n')
        process.stdin.flush()
        assert process.stdout.readline().strip() == (
            'set Impairment(delay_s=0.04, jitter_s=0.0, loss=0.0, cut=True)')
        process.stdin.write('loss=2\nquit\n')
        process.stdin.flush()
        assert process.wait(timeout=20) == 0
        assert 'loss 2.0 is outside 0..1' in process.stderr.read()
    finally:
        if process.poll() is None:
            process.kill()
            process.wait(timeout=10)
