"""``simulate SCENARIO.yaml --out DIR``: run the swarm model offline, no ROS graph.

Writes to DIR:
    trajectories.npz  t (S,), positions and velocities (S, N, 2) in m and m/s, sites (N,),
                      ids (N,), leader_index (-1 for none)
    trajectories.csv  one row per robot and sample: t_s, site, id, leader, x_m, y_m, vx_mps,
                      vy_mps
    snapshots.png     the swarm following the leader on its path at several instants
    speeds.png        every robot's speed over time
    summary.yaml      the final metrics (speed spread, distance to the leader, closest pair)
"""

from __future__ import annotations

import argparse
import csv
from dataclasses import asdict
import pathlib
import sys

import numpy as np
from swarm_control import closed_loop, figures, metrics, scenario
from swarm_control.errors import ControlError, OutputError
import yaml


def write_outputs(result: scenario.Run, spec: scenario.Scenario,
                  out_dir: pathlib.Path) -> dict[str, float]:
    """Write trajectories, figures and summary of ``result`` to ``out_dir``; return the summary.

    Raises:
        OutputError: ``out_dir`` or a file in it cannot be written (the message names it).

    """
    try:
        return _write_outputs(result, spec, out_dir)
    except OSError as error:
        where = error.filename or out_dir
        raise OutputError(f'cannot write {where}: {error.strerror or error}') from None


def _write_outputs(result: scenario.Run, spec: scenario.Scenario,
                   out_dir: pathlib.Path) -> dict[str, float]:
    out_dir.mkdir(parents=True, exist_ok=True)
    leader = -1 if result.leader_index is None else result.leader_index
    np.savez_compressed(out_dir / 'trajectories.npz', t=result.times,
                        positions=result.positions, velocities=result.velocities,
                        sites=np.array(result.sites), ids=result.ids, leader_index=leader)
    with open(out_dir / 'trajectories.csv', 'w', newline='', encoding='utf-8') as stream:
        writer = csv.writer(stream)
        writer.writerow(['t_s', 'site', 'id', 'leader', 'x_m', 'y_m', 'vx_mps', 'vy_mps'])
        for k, t in enumerate(result.times):
            for i, site in enumerate(result.sites):
                x, y = result.positions[k, i]
                vx, vy = result.velocities[k, i]
                writer.writerow([f'{t:.4f}', site, int(result.ids[i]), int(i == leader),
                                 f'{x:.6f}', f'{y:.6f}', f'{vx:.6f}', f'{vy:.6f}'])
    outline = None if spec.leader_path is None else spec.leader_path.outline(200)
    figures.plot_snapshots(result.times, result.positions, result.sites, result.leader_index,
                           outline, spec.snapshots_s, out_dir / 'snapshots.png')
    figures.plot_speed_convergence(result.times, result.velocities, result.sites,
                                   result.leader_index, out_dir / 'speeds.png')
    final = metrics.swarm_metrics(result.positions[-1], result.velocities[-1],
                                  result.leader_index)
    summary = {key: float(value) for key, value in asdict(final).items()}
    summary['duration_s'] = float(result.times[-1])
    with open(out_dir / 'summary.yaml', 'w', encoding='utf-8') as stream:
        yaml.safe_dump(summary, stream, sort_keys=False)
    return summary


def main(argv: list[str] | None = None) -> int:
    """Run the scenario and write the outputs; return 0, or 1 on a bad scenario or output.

    argparse's own usage errors exit with status 2.
    """
    parser = argparse.ArgumentParser(
        prog='simulate', description='Run the swarm model offline and write trajectories '
        'and figures.')
    parser.add_argument('scenario', type=pathlib.Path, help='scenario YAML file')
    parser.add_argument('--out', type=pathlib.Path, required=True, help='output directory')
    args = parser.parse_args(argv)
    try:
        spec = scenario.load_scenario(args.scenario)
        if spec.closed_loop is None:
            result = scenario.run(spec)
        else:
            result = closed_loop.run_closed_loop(spec)
        summary = write_outputs(result, spec, args.out)
    except ControlError as error:
        print(f'{parser.prog}: {error}', file=sys.stderr)
        return 1
    mode = 'model' if spec.closed_loop is None else (
        f'closed loop, {spec.closed_loop.delay_s:g} s link delay')
    print(f'simulate: {len(result.sites)} robots, {len(result.times) - 1} steps ({mode}), '
          f'wrote {args.out}')
    for key, value in summary.items():
        print(f'  {key}: {value:.4g}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
