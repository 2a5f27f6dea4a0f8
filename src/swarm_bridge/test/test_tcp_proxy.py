"""The TCP proxy on loopback: bytes, delay, jitter, rate, stall, cut, CLI, and the real link."""

from __future__ import annotations

from collections.abc import Iterator
import contextlib
import os
import queue
import random
import signal
import socket
import subprocess
import sys
import threading
import time

from conftest import make_states, PACKAGE_ROOT
from link_helpers import Collector, connected, engine, snap, wait_for
import pytest
from swarm_bridge.link import LinkEngine
from swarm_bridge.tcp_proxy import (main, parse_address, ProxyError, run_command, TcpProxy,
                                    Toxics)


class EchoServer:
    """Loopback TCP server on threads: echoes all it reads, closes after the client's EOF."""

    def __init__(self) -> None:
        self.sock = socket.create_server(('127.0.0.1', 0))
        self.port = self.sock.getsockname()[1]
        self.received = 0
        self.open = 0
        self._lock = threading.Lock()
        self._conns: list[socket.socket] = []
        self._threads = [threading.Thread(target=self._accept, daemon=True)]
        self._threads[0].start()

    def _accept(self) -> None:
        while True:
            try:
                conn, _ = self.sock.accept()
            except OSError:
                return
            with self._lock:
                self._conns.append(conn)
                self.open += 1
            thread = threading.Thread(target=self._echo, args=(conn,), daemon=True)
            self._threads.append(thread)
            thread.start()

    def _echo(self, conn: socket.socket) -> None:
        try:
            while data := conn.recv(65536):
                with self._lock:
                    self.received += len(data)
                conn.sendall(data)
        except OSError:
            pass
        finally:
            conn.close()
            with self._lock:
                self.open -= 1

    def close(self) -> None:
        with contextlib.suppress(OSError):
            self.sock.shutdown(socket.SHUT_RDWR)  # Wakes the blocked accept().
        self.sock.close()
        with self._lock:
            conns = list(self._conns)
        for conn in conns:
            with contextlib.suppress(OSError):
                conn.shutdown(socket.SHUT_RDWR)
        for thread in self._threads:
            thread.join(5)
        assert not any(thread.is_alive() for thread in self._threads)


@pytest.fixture
def echo() -> Iterator[EchoServer]:
    server = EchoServer()
    try:
        yield server
    finally:
        server.close()


@contextlib.contextmanager
def proxy_to(port: int, **toxics) -> Iterator[TcpProxy]:
    proxy = TcpProxy(('127.0.0.1', 0), ('127.0.0.1', port), **toxics).start()
    try:
        yield proxy
    finally:
        proxy.stop()
        assert not proxy._thread.is_alive()


def dial(port: int) -> socket.socket:
    sock = socket.create_connection(('127.0.0.1', port), timeout=5)
    sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
    sock.settimeout(5)
    return sock


def recv_exactly(sock: socket.socket, size: int) -> bytes:
    data = bytearray()
    while len(data) < size:
        chunk = sock.recv(size - len(data))
        if not chunk:
            raise EOFError(f'connection closed after {len(data)} of {size} bytes')
        data += chunk
    return bytes(data)


def echo_time(sock: socket.socket, size: int = 100) -> float:
    payload = os.urandom(size)
    started = time.monotonic()
    sock.sendall(payload)
    assert recv_exactly(sock, size) == payload
    return time.monotonic() - started


def assert_nothing_arrives(sock: socket.socket, within_s: float = 0.3) -> None:
    sock.settimeout(within_s)
    try:
        with pytest.raises(TimeoutError):  # Not b'' (closed) and not a reset: silent.
            data = sock.recv(65536)
            raise AssertionError(f'received {len(data)} bytes ({data[:16]!r}...)')
    finally:
        sock.settimeout(5)


def test_bytes_pass_unchanged_both_ways_on_several_connections(echo):
    size, clients = 300_000, 4
    results: dict[int, bytes] = {}
    payloads = {n: random.Random(n).randbytes(size) for n in range(clients)}

    def client(n: int, port: int) -> None:
        with dial(port) as sock:
            sender = threading.Thread(target=_send_in_pieces, args=(sock, payloads[n], n))
            sender.start()
            data = bytearray()
            while chunk := sock.recv(65536):  # Until the echo server closes after our EOF.
                data += chunk
            sender.join(5)
            results[n] = bytes(data)

    with proxy_to(echo.port) as proxy:
        threads = [threading.Thread(target=client, args=(n, proxy.bound_port))
                   for n in range(clients)]
        for thread in threads:
            thread.start()
        for thread in threads:
            thread.join(30)
        assert sorted(results) == list(range(clients))
        for n in range(clients):
            assert results[n] == payloads[n], f'connection {n} changed the bytes'
        wait_for(lambda: proxy.stats().active == 0, 5, 'connections closed')
        stats = proxy.stats()
        assert (stats.upstream_bytes, stats.downstream_bytes) == (size * clients,) * 2
        assert (stats.accepted, stats.held_upstream_bytes, stats.held_downstream_bytes,
                stats.upstream_failures, stats.cut) == (clients, 0, 0, 0, False)


def _send_in_pieces(sock: socket.socket, payload: bytes, seed: int) -> None:
    pieces = random.Random(seed)
    offset = 0
    while offset < len(payload):
        step = pieces.randint(1, 20_000)
        sock.sendall(payload[offset:offset + step])
        offset += step
    sock.shutdown(socket.SHUT_WR)  # The half-close must reach the echo server too.


def test_delay_adds_at_least_its_value_to_every_echo(echo):
    with proxy_to(echo.port) as proxy, dial(proxy.bound_port) as sock:
        plain = [echo_time(sock) for _ in range(20)]
        proxy.configure('upstream', delay_s=0.05)
        one_way = [echo_time(sock) for _ in range(10)]
        # The delay is the toxic's: the best of 20 plain loopback echoes is far below it.
        assert min(plain) < 0.05 <= min(one_way)
        proxy.configure(delay_s=0.05)
        both_ways = [echo_time(sock) for _ in range(10)]
        assert min(both_ways) >= 0.1
        print(f'echo: plain median {sorted(plain)[10] * 1e3:.2f} ms, +50 ms one way median '
              f'{sorted(one_way)[5] * 1e3:.2f} ms, both ways {sorted(both_ways)[5] * 1e3:.2f} ms')


def test_jitter_varies_the_delay_but_never_reorders(echo):
    with proxy_to(echo.port, delay_s=0.02, jitter_s=0.015, seed=7) as proxy, \
            dial(proxy.bound_port) as sock:
        times = [echo_time(sock) for _ in range(30)]
        assert min(times) >= 0.01  # Each way at least delay - jitter = 5 ms.
        assert max(times) - min(times) > 0.005, f'no jitter seen: {times}'
        records = b''.join(n.to_bytes(4, 'big') for n in range(3000))
        got = bytearray()
        reader = threading.Thread(
            target=lambda: got.extend(recv_exactly(sock, len(records))))
        reader.start()
        for offset in range(0, len(records), 8):  # Many small writes: many chunks.
            sock.sendall(records[offset:offset + 8])
        reader.join(20)
        assert bytes(got) == records


def test_rate_limit_paces_the_bytes(echo):
    size = 100_000
    with proxy_to(echo.port) as proxy, dial(proxy.bound_port) as sock:
        payload = os.urandom(size)
        started = time.monotonic()
        sock.sendall(payload)
        assert recv_exactly(sock, size) == payload
        plain_s = time.monotonic() - started
        proxy.configure('upstream', rate_bps=200_000)
        started = time.monotonic()
        sender = threading.Thread(target=sock.sendall, args=(payload,))
        sender.start()
        assert recv_exactly(sock, size) == payload
        limited_s = time.monotonic() - started
        sender.join(5)
    # 100 kB at 200 kB/s, less the first 10 ms piece (2 kB): at least 0.49 s.
    assert limited_s >= (size - 2000) / 200_000
    print(f'100 kB echo: {plain_s * 1e3:.1f} ms plain, {limited_s:.3f} s at 200 kB/s')


def test_stall_keeps_the_connection_open_then_delivers_everything(echo):
    with proxy_to(echo.port) as proxy, dial(proxy.bound_port) as sock:
        echo_time(sock)
        proxy.stall()
        assert proxy.toxics('upstream').stalled and proxy.toxics('downstream').stalled
        payload = os.urandom(50_000)
        sock.sendall(payload)
        wait_for(lambda: proxy.stats().held_upstream_bytes == len(payload), 5,
                 'the proxy holding the stalled bytes')
        assert_nothing_arrives(sock)
        assert echo.received == 100 and echo.open == 1
        assert proxy.stats().active == 1
        proxy.resume()
        assert recv_exactly(sock, len(payload)) == payload
        # One direction only: the client's bytes reach the server, the echo is held.
        proxy.stall('downstream')
        sock.sendall(payload[:10_000])
        wait_for(lambda: echo.received == 100 + 60_000, 5, 'upstream still flowing')
        wait_for(lambda: proxy.stats().held_downstream_bytes == 10_000, 5, 'echo held')
        assert_nothing_arrives(sock)
        proxy.resume('downstream')
        assert recv_exactly(sock, 10_000) == payload[:10_000]
        stats = proxy.stats()
        assert (stats.held_upstream_bytes, stats.held_downstream_bytes) == (0, 0)
        assert stats.accepted == 1


def test_stall_holds_a_close_until_resume(echo):
    with proxy_to(echo.port) as proxy:
        sock = dial(proxy.bound_port)
        echo_time(sock)
        proxy.stall()
        sock.close()
        # Without the stall the close reaches the server within milliseconds.
        deadline = time.monotonic() + 0.3
        while time.monotonic() < deadline:
            assert echo.open == 1, 'the close passed through a stalled proxy'
            time.sleep(0.01)
        proxy.resume()
        wait_for(lambda: echo.open == 0 and proxy.stats().active == 0, 5,
                 'the close passed on after resume')


def test_cut_closes_every_connection_and_refuses_until_restored(echo):
    with proxy_to(echo.port) as proxy:
        port = proxy.bound_port
        socks = [dial(port) for _ in range(3)]
        try:
            for sock in socks:
                echo_time(sock)
            assert proxy.cut() == 3
            for sock in socks:
                assert sock.recv(100) == b''  # Closed (FIN), not left hanging.
            wait_for(lambda: echo.open == 0, 5, 'upstream connections closed')
            with pytest.raises(ConnectionRefusedError):
                socket.create_connection(('127.0.0.1', port), timeout=5)
            stats = proxy.stats()
            assert stats.cut and proxy.is_cut and stats.active == 0 and stats.accepted == 3
            proxy.restore()
            assert not proxy.is_cut and proxy.bound_port == port
            with dial(port) as sock:
                echo_time(sock)
                assert proxy.cut(reset=True) == 1
                with pytest.raises(ConnectionResetError):
                    sock.recv(100)
            proxy.restore()
            with dial(port) as sock:
                echo_time(sock)
        finally:
            for sock in socks:
                sock.close()


def test_cut_drops_held_bytes_and_stop_leaves_nothing_open(echo):
    proxy = TcpProxy(('127.0.0.1', 0), ('127.0.0.1', echo.port)).start()
    try:
        with dial(proxy.bound_port) as sock:
            echo_time(sock)
            proxy.stall()
            sock.sendall(b'x' * 5000)
            wait_for(lambda: proxy.stats().held_upstream_bytes == 5000, 5, 'bytes held')
            assert proxy.cut() == 1
            assert proxy.stats().held_upstream_bytes == 0
            assert sock.recv(100) == b''
        proxy.restore()
        proxy.resume()
        with dial(proxy.bound_port) as sock:
            echo_time(sock)
            proxy.stall()
            sock.sendall(b'y' * 5000)
            wait_for(lambda: proxy.stats().held_upstream_bytes == 5000, 5, 'bytes held')
            proxy.stop()
            assert not proxy._thread.is_alive()
            assert sock.recv(100) == b''
            wait_for(lambda: echo.open == 0, 5, 'upstream side closed')
        with pytest.raises(ConnectionRefusedError):
            socket.create_connection(('127.0.0.1', proxy.bound_port), timeout=5)
    finally:
        proxy.stop()


def test_reset_aborts_connections_and_keeps_accepting(echo):
    with proxy_to(echo.port) as proxy:
        with dial(proxy.bound_port) as first, dial(proxy.bound_port) as second:
            echo_time(first)
            echo_time(second)
            assert proxy.reset() == 2
            for sock in (first, second):
                with pytest.raises(ConnectionResetError):
                    sock.recv(100)
        with dial(proxy.bound_port) as sock:
            echo_time(sock)
        assert not proxy.is_cut


def _free_port() -> int:
    with socket.create_server(('127.0.0.1', 0)) as sock:
        return sock.getsockname()[1]


def test_unreachable_upstream_resets_the_client():
    with proxy_to(_free_port(), connect_timeout_s=2.0) as proxy, \
            dial(proxy.bound_port) as sock:
        with pytest.raises(ConnectionResetError):
            sock.recv(100)
        wait_for(lambda: proxy.stats().upstream_failures == 1, 5, 'failure counted')
        assert proxy.stats().active == 0


@pytest.mark.parametrize('kwargs, expected', [
    ({'delay_s': -0.1}, r'delay_s -0.1 is outside 0..60'),
    ({'jitter_s': 61}, r'jitter_s 61 is outside 0..60'),
    ({'rate_bps': float('nan')}, r'rate_bps nan is outside 0..inf'),
    ({'delay_s': '5'}, r"delay_s must be a number, got '5'"),
    ({'upstream': ('127.0.0.1', 0)}, r'upstream address port 0 is outside 1..65535'),
    ({'listen': ('', 80)}, r"listen address host '' is empty"),
    ({'listen': ('127.0.0.1', 70000)}, r'listen address port 70000 is outside 0..65535'),
    ({'buffer_bytes': 0}, r'buffer_bytes 0 must be a positive integer'),
    ({'connect_timeout_s': 0}, r'connect_timeout_s 0 is outside'),
])
def test_bad_values_are_named(kwargs, expected):
    arguments = {'listen': ('127.0.0.1', 0), 'upstream': ('127.0.0.1', 9), **kwargs}
    with pytest.raises(ProxyError, match=expected):
        TcpProxy(**arguments)


def test_bad_live_changes_are_named_and_change_nothing(echo):
    with proxy_to(echo.port, delay_s=0.01) as proxy:
        with pytest.raises(ProxyError, match='direction .sideways. is not upstream'):
            proxy.configure('sideways', delay_s=0.02)
        with pytest.raises(ProxyError, match='delay_s -1 is outside'):
            proxy.configure(delay_s=-1)
        with pytest.raises(ProxyError, match='stalled must be True or False'):
            proxy.configure(stalled='yes')
        assert proxy.toxics('upstream') == proxy.toxics('downstream') == Toxics(delay_s=0.01)
        with pytest.raises(ProxyError, match="unknown command 'jump'"):
            run_command(proxy, 'jump 3')
        with pytest.raises(ProxyError, match="delay: 'x' is not a number"):
            run_command(proxy, 'delay x')
        with pytest.raises(ProxyError, match='cut takes no argument'):
            run_command(proxy, 'cut now')
    with pytest.raises(ProxyError, match='not running'):
        proxy.cut()


def test_port_in_use_is_reported():
    with socket.create_server(('127.0.0.1', 0)) as taken:
        port = taken.getsockname()[1]
        proxy = TcpProxy(('127.0.0.1', port), ('127.0.0.1', 9))
        with pytest.raises(ProxyError, match=f'cannot listen on 127.0.0.1:{port}'):
            proxy.start()
        proxy.stop()


@pytest.mark.parametrize('text, expected', [
    ('127.0.0.1:80', ('127.0.0.1', 80)),
    ('[::1]:9540', ('::1', 9540)),
    ('localhost:0', ('localhost', 0)),
])
def test_addresses_parse(text, expected):
    assert parse_address(text, 'listen address', allow_port_zero=True) == expected


@pytest.mark.parametrize('argv, expected', [
    (['--upstream', '127.0.0.1:1'], 'the following arguments are required: --listen'),
    (['--listen', '127.0.0.1', '--upstream', '127.0.0.1:1'], "'127.0.0.1' is not HOST:PORT"),
    (['--listen', '127.0.0.1:0', '--upstream', '127.0.0.1:0'],
     'upstream address port 0 is outside 1..65535'),
    (['--listen', '::1:80', '--upstream', 'h:1'], 'write an IPv6 host in brackets'),
    (['--listen', 'h:http', '--upstream', 'h:1'], "port 'http' is not a number"),
    (['--listen', 'h:0', '--upstream', 'h:1', '--delay-ms', '-5'],
     "argument --delay-ms: '-5' is outside 0..60000"),
    (['--listen', 'h:0', '--upstream', 'h:1', '--jitter-ms', 'lots'], "'lots' is not a number"),
    (['--listen', 'h:0', '--upstream', 'h:1', '--jitter-ms', '70000'],
     "argument --jitter-ms: '70000' is outside 0..60000"),
    (['--listen', 'h:0', '--upstream', 'h:1', '--rate-bps', 'inf'],
     "argument --rate-bps: 'inf' is outside 0..inf"),
    (['--listen', 'h:0', '--upstream', 'h:1', '--connect-timeout-s', '0'],
     'connect_timeout_s 0.0 is outside (0, 600]'),
    (['--listen', 'h:0', '--upstream', 'h:1', '--bogus'], 'unrecognized arguments: --bogus'),
])
def test_bad_cli_arguments_exit_with_status_2(capsys, argv, expected):
    with pytest.raises(SystemExit) as exit_info:
        main(argv)
    assert exit_info.value.code == 2
    assert expected in capsys.readouterr().err


def test_cli_port_in_use_exits_with_status_1(capsys):
    with socket.create_server(('127.0.0.1', 0)) as taken:
        port = taken.getsockname()[1]
        assert main(['--listen', f'127.0.0.1:{port}', '--upstream', '127.0.0.1:9']) == 1
    assert f'cannot listen on 127.0.0.1:{port}' in capsys.readouterr().err


class Cli:
    """The tcp_proxy command as a process; its stdout read line by line on a thread."""

    def __init__(self, *args: str) -> None:
        env = {**os.environ, 'PYTHONPATH': f'{PACKAGE_ROOT}{os.pathsep}'
               f'{os.environ.get("PYTHONPATH", "")}'}
        self.process = subprocess.Popen(
            [sys.executable, '-m', 'swarm_bridge.tcp_proxy', *args], stdin=subprocess.PIPE,
            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env,
            cwd=PACKAGE_ROOT)
        self.lines: queue.Queue[str] = queue.Queue()
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self) -> None:
        assert self.process.stdout is not None
        for line in self.process.stdout:
            self.lines.put(line.rstrip('\n'))

    def line(self, timeout_s: float = 10.0) -> str:
        try:
            return self.lines.get(timeout=timeout_s)
        except queue.Empty:
            raise TimeoutError(f'no line from tcp_proxy within {timeout_s} s') from None

    def ask(self, command: str) -> str:
        assert self.process.stdin is not None
        self.process.stdin.write(command + '\n')
        self.process.stdin.flush()
        return self.line()

    def close(self) -> None:
        if self.process.poll() is None:
            self.process.kill()
        self.process.wait(10)
        self._reader.join(5)
        for stream in (self.process.stdin, self.process.stdout, self.process.stderr):
            if stream is not None:
                stream.close()


@pytest.mark.parametrize('stop_signal', [signal.SIGTERM, signal.SIGINT])
def test_cli_answers_commands_and_runs_until_a_signal(echo, stop_signal):
    cli = Cli('--listen', '127.0.0.1:0', '--upstream', f'127.0.0.1:{echo.port}',
              '--delay-ms', '5', '--jitter-ms', '1')
    try:
        first = cli.line()
        assert first.startswith('listening 127.0.0.1:'), first
        assert f'-> 127.0.0.1:{echo.port} upstream delay_ms=5 jitter_ms=1' in first
        port = int(first.split()[1].rsplit(':', 1)[1])
        with dial(port) as sock:
            assert echo_time(sock) >= 2 * 0.004
            answer = cli.ask('delay 30 upstream')
            assert answer.startswith('ok upstream delay_ms=30 jitter_ms=1 rate_bps=0 '
                                     'stalled=no; downstream delay_ms=5 '), answer
            assert echo_time(sock) >= 0.03 + 0.004
            assert 'stalled=yes' in cli.ask('stall')
            sock.sendall(b'held')
            assert_nothing_arrives(sock)
            assert cli.ask('resume').count('stalled=no') == 2
            assert recv_exactly(sock, 4) == b'held'
            assert cli.ask('rate 1000 downstream').endswith('rate_bps=1000 stalled=no')
            stats = cli.ask('stats')
            assert stats.startswith('stats accepted=1 active=1 upstream_bytes=204 '), stats
            assert cli.ask('cut') == 'ok cut: 1 connections closed, refusing new ones'
            assert sock.recv(10) == b''
        with pytest.raises(ConnectionRefusedError):
            socket.create_connection(('127.0.0.1', port), timeout=5)
        assert cli.ask('restore') == f'ok restored: accepting on 127.0.0.1:{port}'
        assert cli.ask('bogus').startswith("error: unknown command 'bogus'")
        assert cli.ask('jitter') == 'error: jitter takes a value and an optional direction'
        assert cli.ask('stall sideways').startswith("error: direction 'sideways' is not")
        assert cli.ask('help').startswith('commands: delay MS [DIR]')
        cli.process.stdin.close()  # End of commands, not of the proxy.
        with dial(port) as sock:
            assert echo_time(sock) >= 0.03
        cli.process.send_signal(stop_signal)
        assert cli.process.wait(10) == 0
        assert cli.line().startswith('stopped accepted=2 active=0')
    finally:
        cli.close()


# -- End to end: two link engines, the client dialling through the proxy. -------------------

@contextlib.contextmanager
def proxied_link(certs, proxy_toxics: dict | None = None, **overrides) -> Iterator[tuple]:
    """Server uc; proxy in front of it; client ucla dialling uc through the proxy."""
    with engine('uc', ['ucla'], certs['uc'], listen=True, **overrides) as (server, at_server), \
            proxy_to(server.bound_port, **(proxy_toxics or {})) as proxy, \
            engine('ucla', [f'uc@127.0.0.1:{proxy.bound_port}'], certs['ucla'],
                   **overrides) as (client, at_client):
        wait_for(lambda: connected(client, 'uc') and connected(server, 'ucla'), 10,
                 'link up through the proxy')
        yield server, at_server, client, at_client, proxy


def _flows(client: LinkEngine, at_server: Collector, seq: int) -> None:
    client.submit(make_states('ucla', seq), time.time_ns())
    wait_for(lambda: any(item.states.seq == seq for item in at_server.items), 10,
             f'matrix {seq} at the server')


def _link_back(client: LinkEngine, server: LinkEngine, at_server: Collector, since: float,
               event: str) -> float:
    """Wait for both ends linked again and matrix 1 across; return the seconds since ``since``."""
    wait_for(lambda: connected(client, 'uc') and connected(server, 'ucla'), 10,
             f'link back after {event}')
    _flows(client, at_server, 1)
    return time.monotonic() - since


def test_link_carries_matrices_through_the_proxy(certs):
    with proxied_link(certs, {'delay_s': 0.02}) as link:
        server, at_server, client, at_client, proxy = link
        for seq in range(20):
            client.submit(make_states('ucla', seq), time.time_ns())
            server.submit(make_states('uc', seq), time.time_ns())
        wait_for(lambda: len(at_server.items) == 20 and len(at_client.items) == 20, 10,
                 '20 matrices each way')
        assert [item.link_seq for item in at_server.items] == list(range(20))
        assert [item.states.seq for item in at_client.items] == list(range(20))
        # 20 ms each way: every echo RTT is at least 40 ms, every one-way delay about 20 ms.
        assert snap(client, 'uc').rtt_s >= 0.04 and snap(server, 'ucla').rtt_s >= 0.04
        assert min(item.delay_s for item in at_server.items + at_client.items) > 0.015
        stats = snap(server, 'ucla')
        assert (stats.received, stats.lost, stats.connects) == (20, 0, 1)
        assert proxy.stats().accepted == 1 and proxy.stats().upstream_bytes > 0


def test_stall_kills_the_link_and_it_comes_back_after_resume(certs):
    slow = {'dead_timeout_s': 1.0, 'handshake_timeout_s': 1.0}
    with proxied_link(certs, **slow) as (server, at_server, client, _, proxy):
        _flows(client, at_server, 0)
        proxy.stall()
        stalled_at = time.monotonic()
        accepted = proxy.stats().accepted
        wait_for(lambda: not connected(client, 'uc'), 5, 'client declaring the link dead')
        dead_s = time.monotonic() - stalled_at
        wait_for(lambda: not connected(server, 'ucla'), 5, 'server declaring the link dead')
        # A 3 s stall, during which the client redials through the stalled proxy.
        wait_for(lambda: proxy.stats().accepted >= accepted + 2
                 and time.monotonic() - stalled_at >= 3.0, 10, 'redials during a 3 s stall')
        assert not connected(client, 'uc') and snap(client, 'uc').connects == 1
        proxy.resume()
        back_s = _link_back(client, server, at_server, time.monotonic(), 'resume')
        assert snap(client, 'uc').connects >= 2
        print(f'stall: link dead after {dead_s:.2f} s (dead_timeout_s 1.0), '
              f'{proxy.stats().accepted - accepted} dials during 3 s, matrices again '
              f'{back_s:.2f} s after resume')


def test_cut_and_restore_bring_the_link_back(certs):
    with proxied_link(certs) as (server, at_server, client, _, proxy):
        _flows(client, at_server, 0)
        assert proxy.cut() == 1
        cut_at = time.monotonic()
        wait_for(lambda: not connected(client, 'uc') and not connected(server, 'ucla'), 5,
                 'both ends seeing the cut')
        down_s = time.monotonic() - cut_at
        with pytest.raises(ConnectionRefusedError):
            socket.create_connection(('127.0.0.1', proxy.bound_port), timeout=5)
        assert proxy.stats().accepted == 1  # The client's redials were refused.
        proxy.restore()
        back_s = _link_back(client, server, at_server, time.monotonic(), 'restore')
        assert snap(client, 'uc').connects == 2
        print(f'cut: link down after {down_s * 1e3:.0f} ms, matrices again {back_s:.2f} s '
              'after restore')
