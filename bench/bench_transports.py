"""The bridge's transports side by side over one lossy path: TLS/TCP, Zenoh reliable, latest value.

Run from the repository root with the environment sourced, as root (namespaces, TUN):

    python bench/bench_transports.py [--seconds 40] [--delay-ms 120] [--jitter-ms 10]
                                     [--loss-percent 1]
                                     [--transports tls,zenoh,zenoh-latest,tls-datagrams]
                                     [--paths 30:5,120:10] [--cuts 5,20]

Two network namespaces joined by ``swarm_testing.impair.TunRelay`` (the same delay, jitter and
loss both ways; FIFO jitter, so the path itself never reorders). For each transport, the
receiving site ``uc`` runs in one namespace and the sending site ``ucla`` in the other, each
its own process (Zenoh's runtime threads belong to one namespace per process):

- ``tls``: ``LinkEngine``, uc listening, ucla dialling (TLS/TCP, the default transport);
- ``tls-datagrams``: the same with ``datagrams`` (the TLS link's latest-value mode): matrices
  as UDP datagrams sealed with keys given over the TLS link (ChaCha20-Poly1305), none
  delivered after a newer one;
- ``zenoh``: ``ZenohEngine`` peers, reliable, over ``tls/`` (TCP);
- ``zenoh-latest``: ``ZenohEngine`` peers, latest-value mode (``reliable`` False), over
  ``quic/...?mixed_rel=1``: matrices as QUIC datagrams, none republished after a newer one;
- ``zenoh-udp-plain`` (only if asked for): the latest-value mode over plain ``udp/`` (best
  effort) beside ``tcp/`` (the rest): UNENCRYPTED, a reference for what QUIC's congestion
  control costs the datagrams, not a candidate.

Once linked, ucla offers a 10-robot matrix every 20 ms (50 Hz) for ``--seconds``; uc records
every matrix it hands to ROS (after the latest-value filter). Printed per transport: the
delay from the offer to the hand-off (one host, one clock: no offset estimate in it) p50,
p95, p99 and max, the fraction of offered matrices delivered, and how many were delivered
after a newer one (out of order). Certificates are made fresh (mutual TLS everywhere).

``--paths DELAY:JITTER,...`` (ms) runs every transport on each path in turn (the same loss),
in place of ``--delay-ms``/``--jitter-ms``. ``--cuts S,...`` adds, on the last path, a run per
transport and cut: ucla offers for 5 s, the path is cut both ways for S s, then restored, and
ucla offers 10 s more. Printed per cut: the time from the restore to the first delivered
matrix offered after it (fresh states again), how many matrices offered before the cut were
still delivered after the restore (stale ones), and the delivered fraction.
"""

from __future__ import annotations

import argparse
import json
import os
import pathlib
import signal
import subprocess
import sys
import tempfile
import threading
import time

ROOT = pathlib.Path(__file__).resolve().parents[1]
PACKAGE = ROOT / 'src' / 'swarm_bridge'
sys.path[:0] = [str(PACKAGE), str(PACKAGE / 'test')]

from states import make_states  # noqa: E402
from swarm_bridge.certs import make_certs, TlsFiles  # noqa: E402

TRANSPORTS = ('tls', 'zenoh', 'zenoh-latest', 'tls-datagrams', 'zenoh-udp-plain')
DEFAULT_TRANSPORTS = ('tls', 'zenoh', 'zenoh-latest', 'tls-datagrams')
PERIOD_S = 0.02
PORT = 7447
LINK_LIMIT_S = 20.0
BEFORE_CUT_S = 5.0  # Offered before a cut (the link settled).
AFTER_CUT_S = 10.0  # Offered after the restore.


def _files(certs: str, site: str) -> TlsFiles:
    return TlsFiles(ca=f'{certs}/ca.pem', cert=f'{certs}/{site}.pem', key=f'{certs}/{site}.key')


def _make_engine(args: argparse.Namespace, on_receive):
    """Build this child's engine: uc (receiver) or ucla (sender) on ``args.transport``."""
    receiving = args.child == 'receiver'
    site, peer = ('uc', 'ucla') if receiving else ('ucla', 'uc')
    tls = _files(args.certs, site)
    if args.transport in ('tls', 'tls-datagrams'):
        from swarm_bridge.link import LinkConfig, LinkEngine, PeerSpec
        spec = PeerSpec(peer) if receiving else PeerSpec(peer, args.address, PORT)
        config = LinkConfig(site=site, peers=(spec,), tls=tls, listen_host=args.address,
                            listen_port=PORT if receiving else None,
                            datagrams=args.transport == 'tls-datagrams')
        return LinkEngine(config, on_receive=on_receive)
    from swarm_bridge.zenoh_link import ZenohEngine, ZenohLinkConfig
    latest = args.transport != 'zenoh'
    endpoints: tuple[str, ...] = (f'tls/{args.address}:{PORT}',)
    if args.transport == 'zenoh-latest':
        endpoints = (f'quic/{args.address}:{PORT}?mixed_rel=1',)
    elif args.transport == 'zenoh-udp-plain':  # A reference only: NOT encrypted.
        endpoints = (f'tcp/{args.address}:{PORT}?rel=1', f'udp/{args.address}:{PORT}?rel=0')
        tls = None
    config = ZenohLinkConfig(site=site, peers=(peer,), tls=tls, reliable=not latest,
                             listen=endpoints if receiving else (),
                             connect=() if receiving else endpoints)
    return ZenohEngine(config, on_receive=on_receive)


def _connected(engine) -> bool:
    return all(snap.connected for snap in engine.snapshot())


def run_receiver(args: argparse.Namespace) -> None:
    """Record every matrix handed over (seq, receive and offer times) until SIGTERM."""
    records: list[tuple[int, int, int]] = []
    holder: list = []

    def on_receive() -> None:
        records.extend((item.link_seq, item.recv_ns, item.source_ns)
                       for item in holder[0].inbound.drain())

    engine = _make_engine(args, on_receive)
    holder.append(engine)
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    engine.start()
    print('ready', flush=True)
    stop.wait()
    engine.stop()
    pathlib.Path(args.out).write_text(json.dumps({'records': records}))


def run_sender(args: argparse.Namespace) -> None:
    """Once linked, offer a matrix every 20 ms for ``args.seconds``; write how many."""
    engine = _make_engine(args, lambda: None)
    engine.start()
    deadline = time.monotonic() + LINK_LIMIT_S
    while not _connected(engine):
        if time.monotonic() > deadline:
            engine.stop()
            raise SystemExit(f'{args.transport}: not linked within {LINK_LIMIT_S} s')
        time.sleep(0.01)
    time.sleep(1.0)  # Both ends' clock estimates settle.
    offered = int(args.seconds / PERIOD_S)
    print('offering', flush=True)  # A cut run's parent times the cut from here.
    start = time.monotonic()
    for seq in range(offered):
        time.sleep(max(0.0, start + seq * PERIOD_S - time.monotonic()))
        engine.submit(make_states('ucla', seq), time.time_ns())
    time.sleep(3.0)  # What is in flight (retransmissions included) lands.
    engine.stop()
    pathlib.Path(args.out).write_text(json.dumps({'offered': offered}))


def _percentile(values: list[float], fraction: float) -> float:
    ordered = sorted(values)
    return ordered[min(len(ordered) - 1, int(fraction * len(ordered)))]


def summarize(records: list[list[int]], offered: int,
              cut_ns: tuple[int, int] | None = None) -> dict[str, float]:
    """Delay percentiles (ms), delivered fraction and out-of-order count of one run.

    ``cut_ns``: (cut, restore) wall times of a cut run: adds the seconds from the restore to
    the first delivery of a matrix offered after it (None: none came) and the count of
    matrices offered before the cut delivered after the restore.
    """
    delays_ms = [(recv_ns - source_ns) * 1e-6 for _, recv_ns, source_ns in records]
    seqs = [seq for seq, _, _ in records]
    newest, out_of_order = -1, 0
    for seq in seqs:
        if seq < newest:
            out_of_order += 1
        newest = max(newest, seq)
    delivered = len({seq for seq in seqs if 0 <= seq < offered})
    summary = {'p50': _percentile(delays_ms, 0.50), 'p95': _percentile(delays_ms, 0.95),
               'p99': _percentile(delays_ms, 0.99), 'max': max(delays_ms),
               'delivered': delivered / offered, 'out_of_order': out_of_order,
               'duplicates': len(seqs) - len(set(seqs)), 'offered': offered}
    if cut_ns is not None:
        cut, restore = cut_ns
        fresh = [recv_ns for _, recv_ns, source_ns in records if source_ns >= restore]
        summary['fresh_after_s'] = (min(fresh) - restore) * 1e-9 if fresh else None
        summary['stale_after'] = sum(1 for _, recv_ns, source_ns in records
                                     if recv_ns >= restore and source_ns < cut)
    return summary


def run_one(transport: str, relay, certs: str, seconds: float, work: pathlib.Path,
            cut_s: float | None = None) -> dict:
    """Run receiver and sender of ``transport`` in their namespaces; return the summary.

    With ``cut_s``, ucla offers for BEFORE_CUT_S + ``cut_s`` + AFTER_CUT_S and the path is
    cut for ``cut_s`` after the first BEFORE_CUT_S.
    """
    if cut_s is not None:
        seconds = BEFORE_CUT_S + cut_s + AFTER_CUT_S
    base = [sys.executable, str(pathlib.Path(__file__).resolve()), '--transport', transport,
            '--certs', certs, '--address', relay.addr_b, '--seconds', str(seconds)]
    tag = transport if cut_s is None else f'{transport}_cut{cut_s:g}'
    received, offered = work / f'{tag}_received.json', work / f'{tag}_sent.json'
    cut_ns = None
    receiver = subprocess.Popen(
        ['ip', 'netns', 'exec', relay.ns_b, *base, '--child', 'receiver', '--out',
         str(received)], stdout=subprocess.PIPE, text=True)
    try:
        assert receiver.stdout is not None
        if receiver.stdout.readline().strip() != 'ready':
            raise SystemExit(f'{transport}: the receiver did not start')
        sender = subprocess.Popen(['ip', 'netns', 'exec', relay.ns_a, *base, '--child',
                                   'sender', '--out', str(offered)], stdout=subprocess.PIPE,
                                  text=True)
        try:
            assert sender.stdout is not None
            if sender.stdout.readline().strip() != 'offering':
                raise SystemExit(f'{transport}: the sender did not link')
            if cut_s is not None:
                time.sleep(BEFORE_CUT_S)
                cut = time.time_ns()
                relay.cut(True)
                time.sleep(cut_s)
                restore = time.time_ns()
                relay.cut(False)
                cut_ns = (cut, restore)
            if sender.wait(timeout=seconds + 60) != 0:
                raise SystemExit(f'{transport}: the sender failed ({sender.returncode})')
        finally:
            if sender.poll() is None:
                sender.kill()
                sender.wait(timeout=30)
    finally:
        receiver.send_signal(signal.SIGTERM)
        receiver.wait(timeout=30)
    return summarize(json.loads(received.read_text())['records'],
                     json.loads(offered.read_text())['offered'], cut_ns)


def _paths(args: argparse.Namespace, parser: argparse.ArgumentParser) -> list[tuple[float,
                                                                                    float]]:
    """Return the (delay, jitter) ms of every path to run: ``--paths`` or the one path."""
    if not args.paths:
        return [(args.delay_ms, args.jitter_ms)]
    paths = []
    for text in args.paths.split(','):
        delay, _, jitter = text.partition(':')
        try:
            paths.append((float(delay), float(jitter or 0)))
        except ValueError:
            parser.error(f'--paths: {text!r} is not DELAY_MS:JITTER_MS')
    return paths


def main() -> int:
    """Parse the arguments; run the children, or the whole benchmark."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--seconds', type=float, default=40.0)
    parser.add_argument('--delay-ms', type=float, default=120.0)
    parser.add_argument('--jitter-ms', type=float, default=10.0)
    parser.add_argument('--loss-percent', type=float, default=1.0)
    parser.add_argument('--transports', default=','.join(DEFAULT_TRANSPORTS))
    parser.add_argument('--paths', help='DELAY_MS:JITTER_MS,... (in place of --delay-ms and '
                        '--jitter-ms)')
    parser.add_argument('--cuts', default='', help='cut lengths, s, comma-separated: a cut run '
                        'per transport and cut, on the last path')
    parser.add_argument('--seed', type=int, default=13)
    parser.add_argument('--keep', help='directory to keep the raw records in (JSON)')
    parser.add_argument('--child', choices=('receiver', 'sender'), help=argparse.SUPPRESS)
    parser.add_argument('--transport', choices=TRANSPORTS, help=argparse.SUPPRESS)
    parser.add_argument('--certs', help=argparse.SUPPRESS)
    parser.add_argument('--address', help=argparse.SUPPRESS)
    parser.add_argument('--out', help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.child == 'receiver':
        run_receiver(args)
        return 0
    if args.child == 'sender':
        run_sender(args)
        return 0
    from swarm_testing.impair import Impairment, NetnsPair, TunRelay
    transports = [name for name in args.transports.split(',') if name]
    for name in transports:
        if name not in TRANSPORTS:
            parser.error(f'transport {name!r} is not one of {", ".join(TRANSPORTS)}')
    try:
        cuts = [float(text) for text in args.cuts.split(',') if text]
    except ValueError:
        parser.error(f'--cuts: {args.cuts!r} is not a list of seconds')
    paths = _paths(args, parser)
    header = (f'{"transport":<14}{"p50 ms":>9}{"p95 ms":>9}{"p99 ms":>9}{"max ms":>9}'
              f'{"delivered":>11}{"out of order":>14}{"dup":>5}')
    with tempfile.TemporaryDirectory() as tmp:
        work = pathlib.Path(args.keep or tmp)
        work.mkdir(parents=True, exist_ok=True)
        certs = work / 'certs'
        make_certs(certs, ['ucla', 'uc'])
        os.chmod(tmp, 0o755)
        for path_number, (delay_ms, jitter_ms) in enumerate(paths):
            impairment = Impairment(delay_s=delay_ms * 1e-3, jitter_s=jitter_ms * 1e-3,
                                    loss=args.loss_percent * 1e-2)
            print(f'path: {delay_ms:g} ms +- {jitter_ms:g} ms one way, '
                  f'{args.loss_percent:g} % loss each way; {args.seconds:g} s at 50 Hz per '
                  'transport', flush=True)
            print(header, flush=True)
            for name in transports:
                with NetnsPair('swz') as pair, TunRelay(pair.ns_a, pair.ns_b,
                                                        impairment=impairment,
                                                        seed=args.seed) as relay:
                    result = run_one(name, relay, str(certs), args.seconds, work)
                print(f'{name:<14}{result["p50"]:9.1f}{result["p95"]:9.1f}{result["p99"]:9.1f}'
                      f'{result["max"]:9.1f}{result["delivered"] * 100:10.2f}%'
                      f'{result["out_of_order"]:14d}{result["duplicates"]:5d}', flush=True)
            if path_number < len(paths) - 1 or not cuts:
                continue
            for cut_s in cuts:
                print(f'cut: {cut_s:g} s, both ways, on this path ({BEFORE_CUT_S:g} s offered '
                      f'before, {AFTER_CUT_S:g} s after)', flush=True)
                print(f'{"transport":<14}{"fresh after s":>14}{"stale after":>12}'
                      f'{"delivered":>11}{"out of order":>14}', flush=True)
                for name in transports:
                    with NetnsPair('swz') as pair, TunRelay(pair.ns_a, pair.ns_b,
                                                            impairment=impairment,
                                                            seed=args.seed) as relay:
                        result = run_one(name, relay, str(certs), args.seconds, work, cut_s)
                    fresh = result['fresh_after_s']
                    fresh_text = 'never' if fresh is None else f'{fresh:.3f}'
                    print(f'{name:<14}{fresh_text:>14}{result["stale_after"]:12d}'
                          f'{result["delivered"] * 100:10.2f}%{result["out_of_order"]:14d}',
                          flush=True)
    return 0


if __name__ == '__main__':
    sys.exit(main())
