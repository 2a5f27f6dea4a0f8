"""N sites through one Zenoh router on loopback: every matrix to every other site, once.

Run from the repository root with the environment sourced:

    python bench/bench_sites_router.py [--sites 10] [--seconds 20] [--robots 10] [--rate-hz 50]

Issue 13's scale-out target: ten sites through one router on this machine, every matrix
reaches every other site once, added latency p50 at most 2 ms on loopback paths. One router
(the installed ``router`` executable, mutual TLS, access control for the listed
sites) and one process per site, each a ``ZenohEngine`` client of the router that lists every
other site as a peer (reliable: congestion control BLOCK behind its bounded send queue, whose
overflow is counted and printed) (what the bridge node runs on ``transport: zenoh``). Once every site is
linked to every other, each offers a matrix of ``--robots`` robots at ``--rate-hz`` for
``--seconds`` and records what it hands over (peer, link sequence, offer and hand-off
times). One host, one clock: the delay is the offer-to-hand-off time, with no offset
estimate in it. Printed: per ordered pair of sites the matrices delivered (unique), the
duplicates, those delivered after a newer one, and the delay percentiles over all pairs and
for the worst pair; the load average before and after.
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

ROUTER = ROOT / 'install' / 'swarm_bridge' / 'lib' / 'swarm_bridge' / 'router'
LINK_LIMIT_S = 60.0
DRAIN_S = 3.0


def _files(certs: str, name: str) -> TlsFiles:
    return TlsFiles(ca=f'{certs}/ca.pem', cert=f'{certs}/{name}.pem', key=f'{certs}/{name}.key')


def run_site(args: argparse.Namespace) -> None:
    """One site: link to every other, wait for 'go' on stdin, offer, record, write JSON."""
    from swarm_bridge.zenoh_link import ZenohEngine, ZenohLinkConfig
    sites = args.names.split(',')
    peers = tuple(name for name in sites if name != args.child)
    records: list[tuple[str, int, int, int]] = []
    holder: list = []
    lock = threading.Lock()

    def on_receive() -> None:
        with lock:
            records.extend((item.peer, item.link_seq, item.recv_ns, item.source_ns)
                           for item in holder[0].inbound.drain())

    config = ZenohLinkConfig(site=args.child, peers=peers, tls=_files(args.certs, args.child),
                             mode='client', connect=(args.endpoint,))
    engine = ZenohEngine(config, on_receive=on_receive)
    holder.append(engine)
    engine.start()
    deadline = time.monotonic() + LINK_LIMIT_S
    while not all(snap.connected for snap in engine.snapshot()):
        if time.monotonic() > deadline:
            engine.stop()
            waiting = [snap.peer for snap in engine.snapshot() if not snap.connected]
            raise SystemExit(f'{args.child}: not linked to {waiting} within {LINK_LIMIT_S} s')
        time.sleep(0.02)
    print('linked', flush=True)
    if sys.stdin.readline().strip() != 'go':
        engine.stop()
        raise SystemExit(f'{args.child}: no go')
    period = 1.0 / args.rate_hz
    offered = int(args.seconds * args.rate_hz)
    start = time.monotonic()
    for seq in range(offered):
        time.sleep(max(0.0, start + seq * period - time.monotonic()))
        engine.submit(make_states(args.child, seq, count=args.robots), time.time_ns())
    time.sleep(DRAIN_S)
    engine.stop()
    with lock:
        pathlib.Path(args.out).write_text(json.dumps({
            'offered': offered, 'records': records, 'send_dropped': engine.send_dropped}))


def _percentile(values: list[float], fraction: float) -> float:
    ordered = sorted(values)
    return ordered[min(len(ordered) - 1, int(fraction * len(ordered)))]


def summarize(results: dict[str, dict]) -> dict:
    """Per ordered pair (sender -> receiver): delivered, duplicates, out of order, delays."""
    pairs = {}
    for receiver, result in results.items():
        by_peer: dict[str, list[tuple[int, float]]] = {}
        for peer, seq, recv_ns, source_ns in result['records']:
            by_peer.setdefault(peer, []).append((seq, (recv_ns - source_ns) * 1e-6))
        for sender in results:
            if sender == receiver:
                continue
            got = by_peer.get(sender, [])
            offered = results[sender]['offered']
            seqs = [seq for seq, _ in got]
            newest, out_of_order = -1, 0
            for seq in seqs:
                out_of_order += seq < newest
                newest = max(newest, seq)
            missing = sorted(set(range(offered)) - set(seqs))
            pairs[f'{sender}->{receiver}'] = {
                'offered': offered, 'missing': missing,
                'delivered': len({seq for seq in seqs if 0 <= seq < offered}),
                'duplicates': len(seqs) - len(set(seqs)), 'out_of_order': out_of_order,
                'delays_ms': [delay for _, delay in got]}
    return pairs


def _delay_row(label: str, delays: list[float]) -> str:
    if not delays:
        return f'{label:<22}{"none delivered":>36}'
    return (f'{label:<22}{_percentile(delays, 0.5):9.2f}{_percentile(delays, 0.95):9.2f}'
            f'{_percentile(delays, 0.99):9.2f}{max(delays):9.2f}')


def main() -> int:
    """Parse the arguments; run one site, or the whole benchmark."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--sites', type=int, default=10)
    parser.add_argument('--seconds', type=float, default=20.0)
    parser.add_argument('--robots', type=int, default=10)
    parser.add_argument('--rate-hz', type=float, default=50.0)
    parser.add_argument('--port', type=int, default=17447)
    parser.add_argument('--child', help=argparse.SUPPRESS)
    parser.add_argument('--names', help=argparse.SUPPRESS)
    parser.add_argument('--certs', help=argparse.SUPPRESS)
    parser.add_argument('--endpoint', help=argparse.SUPPRESS)
    parser.add_argument('--out', help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.child:
        run_site(args)
        return 0
    if args.sites < 2:
        parser.error('--sites must be at least 2')
    if not ROUTER.exists():
        parser.error(f'{ROUTER} is missing: build the workspace first (colcon build)')
    names = [f'site{k}' for k in range(args.sites)]
    endpoint = f'tls/127.0.0.1:{args.port}'
    load_before = os.getloadavg()
    print(f'{args.sites} sites through one router on loopback, {args.robots} robots each at '
          f'{args.rate_hz:g} Hz for {args.seconds:g} s; load {load_before[0]:.1f}', flush=True)
    with tempfile.TemporaryDirectory() as tmp:
        work = pathlib.Path(tmp)
        certs = work / 'certs'
        make_certs(certs, [*names, 'router'])
        router_tls = _files(str(certs), 'router')
        router = subprocess.Popen(
            [str(ROUTER), '--listen', endpoint,
             '--ca', router_tls.ca, '--cert', router_tls.cert, '--key', router_tls.key,
             '--sites', *names], stdout=subprocess.PIPE, text=True)
        children = {}
        try:
            if router.stdout is None or not router.stdout.readline().startswith('router '):
                raise SystemExit('the router did not start')
            common = [sys.executable, str(pathlib.Path(__file__).resolve()), '--names',
                      ','.join(names), '--certs', str(certs), '--endpoint', endpoint,
                      '--seconds', str(args.seconds), '--robots', str(args.robots),
                      '--rate-hz', str(args.rate_hz)]
            for name in names:
                children[name] = subprocess.Popen(
                    [*common, '--child', name, '--out', str(work / f'{name}.json')],
                    stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
            for name, child in children.items():
                if child.stdout is None or child.stdout.readline().strip() != 'linked':
                    raise SystemExit(f'{name} did not link')
            for child in children.values():
                if child.stdin is not None:
                    child.stdin.write('go\n')
                    child.stdin.flush()
            for name, child in children.items():
                if child.wait(timeout=args.seconds + DRAIN_S + 60) != 0:
                    raise SystemExit(f'{name} failed')
        finally:
            for child in children.values():
                if child.poll() is None:
                    child.kill()
                    child.wait(timeout=10)
            router.send_signal(signal.SIGTERM)
            router.wait(timeout=30)
        results = {name: json.loads((work / f'{name}.json').read_text()) for name in names}
    pairs = summarize(results)
    offered = sum(pair['offered'] for pair in pairs.values())
    delivered = sum(pair['delivered'] for pair in pairs.values())
    duplicates = sum(pair['duplicates'] for pair in pairs.values())
    out_of_order = sum(pair['out_of_order'] for pair in pairs.values())
    short = {label: pair for label, pair in pairs.items() if pair['delivered'] < pair['offered']}
    all_delays = [delay for pair in pairs.values() for delay in pair['delays_ms']]
    worst = max(pairs, key=lambda label: _percentile(pairs[label]['delays_ms'] or [1e9], 0.5))
    send_dropped = sum(result['send_dropped'] for result in results.values())
    print(f'{len(pairs)} ordered pairs: {delivered}/{offered} matrices delivered '
          f'({delivered / offered * 100:.3f} %), {duplicates} duplicates, '
          f'{out_of_order} out of order; pairs short of every matrix: '
          f'{len(short)}; pushed out of full send queues (counted): {send_dropped}')
    for label in sorted(short)[:5]:
        missing = short[label]['missing']
        print(f'  {label}: {len(missing)} missing, seqs {missing[:8]}')
    print(f'{"delay (ms)":<22}{"p50":>9}{"p95":>9}{"p99":>9}{"max":>9}')
    print(_delay_row('all pairs', all_delays))
    print(_delay_row(f'worst pair {worst}', pairs[worst]['delays_ms']))
    print(f'load average after: {os.getloadavg()[0]:.1f}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
