"""Control under link delay: the controllers' ways of predicting remote robots, side by side.

Usage (repository root, environment sourced, after ``colcon build``)::

    python bench/bench_control_delay.py [--seeds 1,2,3] [--duration 40]
        [--conditions 0:0,0.25:0.05,0.5:0,0.5:0.05,0.6:0.1] [--candidates today,model,...]

Runs swarm_control's closed loop (``closed_loop.run_closed_loop``: per-site controllers,
fleet_sim's unicycle robots as experiment 2 runs them (heading gain 20 /s, 10 rad/s), the
paper's experiment 2 scenario) for every candidate at every one-way delay and loss (a lost
matrix is retransmitted a round trip and 0.2 s later and holds the ones behind it, as on the
bridge's TCP link), and prints per candidate and condition the figures the issue asks for,
settled over the last half of each run and averaged over the seeds (worst seed in brackets):
the followers' speed spread (std, m/s), their mean speed over the leader's, and the closest
pair of robots over that half (minimum over the seeds, m).
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import sys
import time

import numpy as np
from swarm_control import closed_loop, metrics, scenario

SCENARIO = os.path.join(os.path.dirname(__file__), '..', 'src', 'swarm_control', 'config',
                        'experiment2_closed_loop.yaml')
# fleet_sim's virtual robots as experiment 2 (and netem) run them (fleet_sim.yaml).
ROBOTS = {'robot': 'unicycle', 'robot_heading_gain': 20.0, 'robot_max_turn_rate_rps': 10.0}
CANDIDATES: dict[str, tuple[dict[str, object], dict[str, float]]] = {
    # name: (LoopSettings changes, MorseParams changes)
    'today': ({'prediction': 'linear', 'remote_stale_timeout_s': 0.5}, {}),
    'linear': ({'prediction': 'linear'}, {}),
    'linear+path': ({'prediction': 'linear', 'leader_known': True}, {}),
    'linear+C0x3': ({'prediction': 'linear'}, {'C0': 0.03}),
    'model_remote': ({'prediction': 'model_remote'}, {}),
    'model_remote+C0x3': ({'prediction': 'model_remote'}, {'C0': 0.03}),
    'model': ({'prediction': 'model'}, {}),
    'model+path': ({'prediction': 'model', 'leader_known': True}, {}),
    # Not a delay remedy: the spacing the 0.15 m asks for (the paper's Cr is 9).
    'model+Cr20': ({'prediction': 'model'}, {'Cr': 20.0}),
}


def settled(run: scenario.Run, last_s: float) -> tuple[float, float, float]:
    """Return (spread, speed ratio, closest pair) over the run's last ``last_s`` seconds."""
    over_time = metrics.metrics_over_time(run.positions, run.velocities, run.leader_index)
    window = run.times >= run.times[-1] - last_s
    return (float(np.mean(over_time['speed_std'][window])),
            float(np.mean(over_time['speed_mean'][window] / over_time['leader_speed'][window])),
            float(np.min(over_time['closest_pair'][window])))


def main(argv: list[str] | None = None) -> int:
    """Run the comparison and print one line per candidate and condition."""
    parser = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    parser.add_argument('--seeds', default='1,2,3')
    parser.add_argument('--duration', type=float, default=40.0)
    parser.add_argument('--conditions', default='0:0,0.25:0.05,0.5:0,0.5:0.05,0.6:0.1',
                        help='delay_s:loss pairs, comma-separated')
    parser.add_argument('--candidates', default=','.join(CANDIDATES))
    parser.add_argument('--jitter', type=float, default=0.0,
                        help='jitter as a fraction of the delay (the sweep uses 0.1)')
    args = parser.parse_args(argv)
    seeds = [int(s) for s in args.seeds.split(',')]
    conditions = [tuple(float(v) for v in c.split(':')) for c in args.conditions.split(',')]
    spec = scenario.load_scenario(SCENARIO)
    spec = dataclasses.replace(spec, duration_s=args.duration)
    print(f'closed loop, experiment 2 (10 + 10 followers, leader 0.2 m/s on a 1 m circle), '
          f'{args.duration:g} s runs, settled over the last {args.duration / 2:g} s, seeds '
          f'{seeds}, jitter {args.jitter:g} x delay, load {open("/proc/loadavg").read().split()[0]}')
    print(f'{"candidate":18s} {"delay s":>7s} {"loss":>5s} {"spread m/s":>17s} '
          f'{"speed ratio":>15s} {"closest m":>9s}')
    started = time.monotonic()
    for name in args.candidates.split(','):
        loop_changes, gains = CANDIDATES[name]
        for delay, loss in conditions:
            figures = []
            for seed in seeds:
                run_spec = dataclasses.replace(spec, seed=seed,
                                               params=spec.params.replace(**gains))
                assert run_spec.closed_loop is not None
                loop = dataclasses.replace(run_spec.closed_loop, delay_s=delay, loss=loss,
                                           loss_mode='retransmit', jitter_s=args.jitter * delay,
                                           **ROBOTS, **loop_changes)
                figures.append(settled(closed_loop.run_closed_loop(run_spec, loop),
                                       args.duration / 2))
            table = np.array(figures)
            print(f'{name:18s} {delay:7.3f} {loss:5.2f} {table[:, 0].mean():8.4f} '
                  f'({table[:, 0].max():.4f}) {table[:, 1].mean():6.3f} ({table[:, 1].min():.3f}) '
                  f'{table[:, 2].min():9.3f}', flush=True)
    print(f'wall time {time.monotonic() - started:.0f} s, load '
          f'{open("/proc/loadavg").read().split()[0]}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
