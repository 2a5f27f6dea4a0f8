"""Hostile clients for the fault-injection tests, run as a process of their own (stdlib only).

``python attackers.py flood PORT --connections 100``: plain TCP connections that send nothing,
each reopened as soon as the server closes it. ``python attackers.py burst PORT --connections 16
--every-s 0.05``: that many new silent connections every period, each left open until the
server closes it. ``python attackers.py frame PORT --frame FILE
[--ca --cert --key]``: connections that each send FILE's bytes (a frame) first thing, over TLS
when given a certificate, reopened as soon as closed. Both run until SIGTERM, then print
``connections N`` (how many they opened) and exit.
"""

from __future__ import annotations

import argparse
import contextlib
import errno
import selectors
import signal
import socket
import ssl
import sys
import threading
import time

_stop = threading.Event()


def flood(host: str, port: int, connections: int, source: str) -> int:
    """Hold ``connections`` silent connections, reopening each as soon as it is closed."""
    selector = selectors.DefaultSelector()
    opened = 0

    def open_one() -> None:
        nonlocal opened
        sock = socket.socket()
        sock.setblocking(False)
        sock.bind((source, 0))
        with contextlib.suppress(BlockingIOError):
            sock.connect((host, port))
        opened += 1
        selector.register(sock, selectors.EVENT_READ)

    for _ in range(connections):
        open_one()
    while not _stop.is_set():
        for _ in range(_close_the_closed(selector, 0.1)):
            try:
                open_one()
            except OSError as error:
                if error.errno not in (errno.EADDRNOTAVAIL, errno.EMFILE):
                    raise
    return opened


def burst(host: str, port: int, connections: int, every_s: float, source: str) -> int:
    """Open ``connections`` silent connections every ``every_s``; close those the server closed."""
    selector = selectors.DefaultSelector()
    opened = 0
    next_burst = time.monotonic()
    while not _stop.is_set():
        if time.monotonic() >= next_burst:
            next_burst += every_s
            for _ in range(connections):
                sock = socket.socket()
                sock.setblocking(False)
                try:
                    sock.bind((source, 0))
                    with contextlib.suppress(BlockingIOError):
                        sock.connect((host, port))
                except OSError as error:
                    sock.close()
                    if error.errno not in (errno.EADDRNOTAVAIL, errno.EMFILE):
                        raise
                    break
                opened += 1
                selector.register(sock, selectors.EVENT_READ)
        _close_the_closed(selector, max(0.0, next_burst - time.monotonic()))
    return opened


def _close_the_closed(selector: selectors.BaseSelector, timeout_s: float) -> int:
    """Wait up to ``timeout_s``; close the connections the server closed; return how many."""
    closed = 0
    for key, _ in selector.select(timeout_s):
        sock = key.fileobj
        try:
            data = sock.recv(4096)  # type: ignore[union-attr]
        except BlockingIOError:
            continue
        except OSError:
            data = b''
        if data:
            continue  # A bye: the close follows.
        selector.unregister(sock)
        sock.close()  # type: ignore[union-attr]
        closed += 1
    return closed


def send_frames(host: str, port: int, connections: int, frame: bytes,
                context: ssl.SSLContext | None) -> int:
    """Keep ``connections`` threads each connecting and sending ``frame`` first thing."""
    counts = [0] * connections

    def attack(index: int) -> None:
        while not _stop.is_set():
            try:
                with socket.create_connection((host, port), timeout=2) as raw:
                    counts[index] += 1
                    sock = (context.wrap_socket(raw, server_hostname='uc')
                            if context is not None else raw)
                    sock.sendall(frame)
                    while sock.recv(65536):
                        pass
            except (OSError, ssl.SSLError):
                pass

    threads = [threading.Thread(target=attack, args=(i,), daemon=True)
               for i in range(connections)]
    for thread in threads:
        thread.start()
    while not _stop.wait(0.1):
        pass
    return sum(counts)


def main(argv: list[str] | None = None) -> int:
    """Run one attack until SIGTERM; print how many connections it opened."""
    parser = argparse.ArgumentParser(prog='attackers')
    parser.add_argument('kind', choices=('flood', 'burst', 'frame'))
    parser.add_argument('port', type=int)
    parser.add_argument('--host', default='127.0.0.1')
    parser.add_argument('--source', default='127.0.0.1')
    parser.add_argument('--connections', type=int, default=100)
    parser.add_argument('--every-s', type=float, default=0.05)
    parser.add_argument('--frame')
    parser.add_argument('--ca')
    parser.add_argument('--cert')
    parser.add_argument('--key')
    args = parser.parse_args(argv)
    signal.signal(signal.SIGTERM, lambda *_: _stop.set())
    print('ready', flush=True)
    if args.kind == 'flood':
        opened = flood(args.host, args.port, args.connections, args.source)
    elif args.kind == 'burst':
        opened = burst(args.host, args.port, args.connections, args.every_s, args.source)
    else:
        context = None
        if args.cert:
            context = ssl.create_default_context(ssl.Purpose.SERVER_AUTH, cafile=args.ca)
            context.load_cert_chain(args.cert, args.key)
        with open(args.frame, 'rb') as file:
            frame = file.read()
        opened = send_frames(args.host, args.port, args.connections, frame, context)
    print(f'connections {opened}', flush=True)
    return 0


if __name__ == '__main__':
    sys.exit(main())
