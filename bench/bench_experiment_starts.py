"""Consecutive starts of the main job (experiment 2): how many fail, and why; prints its figures.

  python bench/bench_experiment_starts.py [--runs 50] [--duration 8] [--domain-base 60]
                                          [--keep DIR]

Runs ``experiment 2 --duration D`` (two sites, bridge, recorders, analysis) ``--runs`` times,
one after the other, each into its own run folder (a temporary one unless ``--keep``). A start
fails when the runner exits non-zero or leaves no summary.json; each failure is printed with the
runner's own reason (the node that died, how, and its last log lines), then a summary line.
Issue 18's target: 50 starts, no failure. Run from the repository root with scripts/env.sh
sourced, on a machine that is otherwise as busy as usual.
"""

from __future__ import annotations

import argparse
import os
import pathlib
import subprocess
import sys
import tempfile
import time

REPO = pathlib.Path(__file__).resolve().parents[1]
EXPERIMENT = REPO / 'install' / 'swarm_experiments' / 'lib' / 'swarm_experiments' / 'experiment'


def start_once(out: pathlib.Path, duration_s: float, domain_base: int) -> str | None:
    """Run one experiment 2 into ``out``; return why it failed, or None."""
    try:
        result = subprocess.run(
            [str(EXPERIMENT), '2', '--duration', f'{duration_s:g}', '--out', str(out),
             '--no-progress', '--domain-base', str(domain_base)],
            capture_output=True, text=True, env=dict(os.environ, SWARMNET_ROOT=str(REPO)),
            timeout=duration_s + 180)
    except subprocess.TimeoutExpired:
        return f'no exit within {duration_s + 180:.0f} s'
    if result.returncode != 0:
        reason = result.stderr.strip() or result.stdout.strip()[-2000:]
        return f'exit status {result.returncode}: {reason}'
    if not (out / 'summary.json').is_file():
        return 'exit status 0 but no summary.json'
    return None


def main(argv: list[str] | None = None) -> int:
    """Run the starts, print each failure and the summary; exit 1 if any start failed."""
    parser = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    parser.add_argument('--runs', type=int, default=50, help='consecutive starts (50)')
    parser.add_argument('--duration', type=float, default=8.0, help='seconds per run (8)')
    parser.add_argument('--domain-base', type=int, default=60,
                        help='the sites use ROS domains base+1 and base+2 (60)')
    parser.add_argument('--keep', type=pathlib.Path, default=None,
                        help='keep the run folders here (default: a temporary folder)')
    args = parser.parse_args(argv)
    if not EXPERIMENT.is_file():
        print(f'bench_experiment_starts: {EXPERIMENT} not found: run scripts/setup.sh',
              file=sys.stderr)
        return 1
    failures = []
    started = time.perf_counter()
    with tempfile.TemporaryDirectory() as tmp:
        root = args.keep or pathlib.Path(tmp)
        for run in range(1, args.runs + 1):
            begun = time.perf_counter()
            reason = start_once(root / f'start{run:03d}', args.duration, args.domain_base)
            wall = time.perf_counter() - begun
            if reason is None:
                print(f'start {run}/{args.runs}: ok ({wall:.1f} s)', flush=True)
            else:
                failures.append(run)
                print(f'start {run}/{args.runs}: FAILED after {wall:.1f} s: {reason}',
                      flush=True)
    total = time.perf_counter() - started
    print(f'bench_experiment_starts: {args.runs - len(failures)}/{args.runs} starts of '
          f'experiment 2 (--duration {args.duration:g}) succeeded, {len(failures)} failed'
          + (f' (starts {", ".join(map(str, failures))})' if failures else '')
          + f'; {total:.0f} s in all, {total / max(args.runs, 1):.1f} s per start')
    return 1 if failures else 0


if __name__ == '__main__':
    sys.exit(main())
