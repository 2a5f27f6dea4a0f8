"""Benchmark of the command conversion laws in closed loop: heading gain vs control point.

Run from the repository root with the environment sourced:
    python bench/bench_tracking_laws.py [--seeds 0,2]

Runs swarm_control's shipped closed-loop scenario (config/experiment2_closed_loop.yaml:
two sites of ten, the paper's 0.124 s link delay, 20 Hz controllers) with fleet_sim's
unicycle robots under each law and prints, over t >= 30 s of 60 s: the smallest ratio of the
followers' mean speed to the leader's, the largest speed spread (std / leader's speed), the
largest follower distance to the leader and the closest pair (m, centres) over the run.

- heading law (``HeadingTracking``), gains 3, 6, 10, 20 /s, yaw rate up to max(6.8, gain);
- control point (``PointTracking``, 5 cm ahead, reversing allowed; the controllers model each
  robot there at its last command), yaw rate up to 3, 6.8 (a Khepera III) and 10 rad/s.
"""

from __future__ import annotations

import argparse
import dataclasses
import pathlib

from ament_index_python.packages import get_package_share_directory
from swarm_control import closed_loop, metrics, scenario

SETTLED_S = 30.0


def figures(run: scenario.Run) -> dict[str, float]:
    """Settled figures of one closed-loop run (as swarm_control's closed-loop tests)."""
    over_time = metrics.metrics_over_time(run.positions, run.velocities, run.leader_index)
    settled = run.times >= SETTLED_S
    leader = over_time['leader_speed'][settled]
    return {'ratio_min': float((over_time['speed_mean'][settled] / leader).min()),
            'spread_max': float((over_time['speed_std'][settled] / leader).max()),
            'distance_max_m': float(over_time['leader_distance_max'][settled].max()),
            'closest_pair_m': float(over_time['closest_pair'].min())}


def main() -> None:
    """Print one line per law and seed."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--seeds', default='2', help='scenario seeds, comma-separated')
    args = parser.parse_args()
    config = pathlib.Path(get_package_share_directory('swarm_control')) / 'config'
    spec = scenario.load_scenario(config / 'experiment2_closed_loop.yaml')
    laws = [(f'heading gain {gain:g} /s', {'robot_heading_gain': gain,
                                           'robot_max_turn_rate_rps': max(6.8, gain)})
            for gain in (3.0, 6.0, 10.0, 20.0)]
    laws += [(f'control point 0.05 m, {turn:g} rad/s', {'robot_control_point_m': 0.05,
                                                        'robot_max_turn_rate_rps': turn})
             for turn in (3.0, 6.8, 10.0)]
    for seed in (int(s) for s in args.seeds.split(',')):
        for name, changes in laws:
            settings = dataclasses.replace(spec.closed_loop, robot='unicycle', **changes)
            result = figures(closed_loop.run_closed_loop(dataclasses.replace(spec, seed=seed),
                                                         settings))
            print(f'seed {seed}, {name}: ' + ', '.join(
                f'{key} {value:.3f}' for key, value in result.items()), flush=True)


if __name__ == '__main__':
    main()
