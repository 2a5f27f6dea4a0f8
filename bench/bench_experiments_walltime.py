"""Wall time of the experiment runner against the run length asked for; prints its figures.

  python bench/bench_experiments_walltime.py [--duration 60] [--domain-base 60]

Runs ``experiment 2`` (two sites, bridge, recorders, analysis) into a temporary folder and
prints the wall time, the overhead over ``--duration`` (start-up, ordered stop, analysis) and
the ratio. The issue's target: a 60 s run within 90 s of wall time (ratio <= 1.5).
"""

from __future__ import annotations

import argparse
import json
import os
import pathlib
import subprocess
import tempfile
import time

REPO = pathlib.Path(__file__).resolve().parents[1]


def main() -> None:
    """Run the benchmark and print its figures."""
    parser = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    parser.add_argument('--duration', type=float, default=60.0)
    parser.add_argument('--domain-base', type=int, default=60)
    args = parser.parse_args()
    exe = REPO / 'install' / 'swarm_experiments' / 'lib' / 'swarm_experiments' / 'experiment'
    with tempfile.TemporaryDirectory() as tmp:
        out = pathlib.Path(tmp) / 'run'
        start = time.perf_counter()
        result = subprocess.run(
            [str(exe), '2', '--duration', str(args.duration), '--out', str(out),
             '--no-progress', '--domain-base', str(args.domain_base)],
            capture_output=True, text=True, env=dict(os.environ, SWARMNET_ROOT=str(REPO)),
            timeout=args.duration + 120)
        wall = time.perf_counter() - start
        if result.returncode != 0:
            print(result.stdout + result.stderr)
            raise SystemExit(f'experiment failed with {result.returncode}')
        summary = json.loads((out / 'summary.json').read_text())
    print(f'bench_experiments_walltime: experiment 2, --duration {args.duration:g} s')
    print(f'  wall {wall:.1f} s, overhead {wall - args.duration:.1f} s, '
          f'ratio {wall / args.duration:.2f} (target <= 1.5 at 60 s)')
    for direction, entry in summary['delay'].items():
        print(f'  {direction}: {entry["received"]} matrices, mean delay '
              f'{entry["mean_s"] * 1e3:.2f} ms, p95 {entry["p95_s"] * 1e3:.2f} ms')


if __name__ == '__main__':
    main()
