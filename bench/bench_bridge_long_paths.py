"""Time to link over long paths: two link engines through the TUN relay at 0-600 ms one way.

Run from the repository root with the environment sourced, as root (namespaces, TUN):

    python bench/bench_bridge_long_paths.py [--delays-ms 0,250,500,600] [--trials 3]
                                            [--limit-s 10] [--fixed]

For each one-way delay, ``--trials`` fresh pairs of link engines (TLS, every timeout at its
default) in two network namespaces joined by ``swarm_testing.impair.TunRelay``: the server
``uc`` listens, the client ``ucla`` dials it. Printed per delay, median and worst over the
trials: the time from the first dial to both ends linked, and to the first matrix received by
the server (the client offers one every 20 ms once linked: the hellos, then four echoes each
way before READY). ``--fixed`` adds the same runs with the former fixed timeouts (connect
0.5 s, handshake 2 s, dead link 1 s: the round-trip-following ones pinned there), which never
link over 500 ms one way. A run that does not link within ``--limit-s`` is shown as failed.

``--cut-s S`` measures the recovery instead: once linked, the path is cut (a blackhole) for
S s, then restored; printed is the time from the restore to the first matrix across again.
"""

from __future__ import annotations

import argparse
import logging
import pathlib
import statistics
import sys
import tempfile
import time

ROOT = pathlib.Path(__file__).resolve().parents[1]
PACKAGE = ROOT / 'src' / 'swarm_bridge'
sys.path[:0] = [str(PACKAGE), str(PACKAGE / 'test')]

from link_helpers import connected  # noqa: E402
from netns_links import linked_engines, relayed_path  # noqa: E402
from states import make_states  # noqa: E402
from swarm_bridge.certs import make_certs  # noqa: E402
from swarm_testing.impair import Impairment  # noqa: E402

# The former fixed timeouts: every floor, first-contact value and ceiling at the old constant.
FIXED = {'connect_timeout_s': 0.5, 'connect_timeout_initial_s': 0.5,
         'connect_timeout_max_s': 0.5, 'handshake_timeout_s': 2.0,
         'handshake_timeout_max_s': 2.0, 'dead_timeout_s': 1.0, 'dead_timeout_max_s': 1.0}
_POLL_S = 0.005


def one_run(relay, certs: dict, limit_s: float, settings: dict) -> tuple[float, float] | None:
    """Link once; return (s to both linked, s to the first matrix at the server) or None."""
    with linked_engines(relay, certs, **settings) as (server, at_server, client, _, started):
        deadline = started + limit_s
        linked_s = None
        seq = 0
        while time.monotonic() < deadline:
            if linked_s is None and connected(client, 'uc') and connected(server, 'ucla'):
                linked_s = time.monotonic() - started
            if linked_s is not None:
                if at_server.items:
                    return linked_s, time.monotonic() - started
                client.submit(make_states('ucla', seq), time.time_ns())
                seq += 1
                time.sleep(0.02)  # A 50 Hz site.
            else:
                time.sleep(_POLL_S)
    return None


def one_recovery(relay, certs: dict, limit_s: float, cut_s: float,
                 settings: dict) -> float | None:
    """Link, cut the path ``cut_s``, restore; return s from the restore to a matrix across."""
    with linked_engines(relay, certs, **settings) as (server, at_server, client, _, started):
        while not (connected(client, 'uc') and connected(server, 'ucla')):
            if time.monotonic() > started + limit_s:
                return None
            time.sleep(_POLL_S)
        relay.cut(True)
        time.sleep(cut_s)
        relay.cut(False)
        restored = time.monotonic()
        before = len(at_server.items)
        seq = 0
        while time.monotonic() < restored + limit_s:
            if len(at_server.items) > before:
                return time.monotonic() - restored
            client.submit(make_states('ucla', seq), time.time_ns())
            seq += 1
            time.sleep(0.02)
    return None


def summary(results: list[tuple[float, float] | None]) -> str:
    """Median and worst of the linked runs, and how many failed."""
    done = [result for result in results if result is not None]
    failed = len(results) - len(done)
    if not done:
        return f'{"no link":>16} {"":>16}  {failed}/{len(results)} failed'
    linked = [result[0] for result in done]
    first = [result[1] for result in done]
    return (f'{statistics.median(linked):7.2f} {max(linked):7.2f}  '
            f'{statistics.median(first):7.2f} {max(first):7.2f}  '
            f'{failed}/{len(results)} failed')


def main() -> int:
    """Run the sweep and print its table."""
    parser = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    parser.add_argument('--delays-ms', default='0,250,500,600')
    parser.add_argument('--trials', type=int, default=3)
    parser.add_argument('--limit-s', type=float, default=10.0)
    parser.add_argument('--fixed', action='store_true',
                        help='also run with the former fixed timeouts')
    parser.add_argument('--cut-s', type=float, default=None,
                        help='measure the recovery after a cut of this many seconds')
    args = parser.parse_args()
    logging.getLogger('swarm_bridge').setLevel(logging.ERROR)  # No 'link down' per run.
    delays_ms = [float(text) for text in args.delays_ms.split(',')]
    variants = [('round-trip timeouts', {})]
    if args.fixed:
        variants.append(('former fixed timeouts', FIXED))
    with tempfile.TemporaryDirectory() as workdir:
        certs = make_certs(pathlib.Path(workdir), ['ucla', 'uc'])
        if args.cut_s is not None:
            print(f'{args.trials} trials per point: s from the end of a {args.cut_s:.0f} s cut '
                  'to the first matrix across')
            for name, settings in variants:
                for delay_ms in delays_ms:
                    with relayed_path(Impairment(delay_s=delay_ms / 1000.0)) as relay:
                        times = [one_recovery(relay, certs, args.limit_s, args.cut_s, settings)
                                 for _ in range(args.trials)]
                    shown = ' '.join('failed' if t is None else f'{t:.2f}' for t in times)
                    print(f'{name:<22} {delay_ms:6.0f} ms  {shown}', flush=True)
            return 0
        print(f'{args.trials} trials per point, limit {args.limit_s:.0f} s; seconds from the '
              'first dial, median and worst')
        print(f'{"timeouts":<22} {"one way":>8}  {"linked":>15}  {"first matrix":>15}')
        for name, settings in variants:
            for delay_ms in delays_ms:
                with relayed_path(Impairment(delay_s=delay_ms / 1000.0)) as relay:
                    results = [one_run(relay, certs, args.limit_s, settings)
                               for _ in range(args.trials)]
                print(f'{name:<22} {delay_ms:6.0f} ms  {summary(results)}', flush=True)
    return 0


if __name__ == '__main__':
    sys.exit(main())
