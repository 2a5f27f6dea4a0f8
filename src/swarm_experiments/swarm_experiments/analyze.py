"""``analyze RUN_DIR``: the figures, summary.json and report of a run, remade from its files.

Reads ``bags/<site>/`` (rosbag2) and ``links/link_*.csv`` (bridge delay logs) and writes
``figures/snapshots.png``, ``figures/delay.png`` (when there are link logs),
``figures/delay_histogram.png``, ``figures/speeds.png``, ``summary.json`` and ``report.html``
(the page of all of it, ``report``). ``run.json`` (what the runner started) and ``relay.json``
(a netem run's relay counts) are copied into the summary when present. Works on any run
folder with that layout, real robots included.
"""

from __future__ import annotations

import argparse
import json
import pathlib
import sys
from typing import Any

import numpy as np
from swarm_control.figures import site_colors

from swarm_experiments.analysis import (arena_clearance, body_clearance, load_run, Run,
                                        summarize)
from swarm_experiments.errors import AnalysisError, ExperimentError
from swarm_experiments.figures import (plot_delay_histograms, plot_delays, plot_snapshots,
                                       plot_speeds)
from swarm_experiments.frames import trajectories
from swarm_experiments.report import build_report, replay_data
from swarm_experiments.testbeds import BODY_FOOTPRINTS
from swarm_msgs_py.frame_map import area_in_swarm, FrameMap


def analyze(run_dir: pathlib.Path, view: str | None = None) -> dict[str, Any]:
    """Write the figures, summary.json and report.html of ``run_dir``; return the summary."""
    experiment = _read_json(run_dir / 'run.json')
    arenas = site_arenas(experiment)
    run = load_run(run_dir, view=view,
                   frame_maps={site: frame_map for site, (_, frame_map) in arenas.items()})
    summary = summarize(run)
    figures = run_dir / 'figures'
    figures.mkdir(exist_ok=True)
    made = []
    missing = {}
    outlines = {site: area_in_swarm(frame_map, (0.0, 0.0), arena)
                for site, (arena, frame_map) in arenas.items()}

    def snapshots(run: Run, path: pathlib.Path) -> pathlib.Path:
        return plot_snapshots(run, path, arenas=outlines)

    for name, plot, wanted in (('snapshots', snapshots, True),
                               ('speeds', plot_speeds, True),
                               ('delay', plot_delays, bool(run.links)),
                               ('delay_histogram', plot_delay_histograms, bool(run.links))):
        if not wanted:
            continue
        try:
            made.append(plot(run, figures / f'{name}.png'))
        except AnalysisError as error:
            # A run too short for a figure (e.g. stopped before the bridge connected).
            missing[name] = str(error)
    summary['figures'] = [str(p.relative_to(run_dir)) for p in made]
    summary['figures_not_made'] = missing
    relay = _read_json(run_dir / 'relay.json')
    for key, content in (('experiment', experiment), ('relay', relay)):
        if content is not None:
            summary[key] = content
    summary['clearance'] = clearances(run, experiment)
    summary['arena'] = inside_arena(run, experiment, arenas)
    (run_dir / 'summary.json').write_text(json.dumps(summary, indent=2) + '\n')
    write_report(run, summary, made, outlines)
    return summary


def _read_json(path: pathlib.Path) -> Any:
    if not path.exists():
        return None
    try:
        return json.loads(path.read_text())
    except ValueError as error:
        raise AnalysisError(f'{path}: not JSON: {error}') from None


SiteArenas = dict[str, tuple[tuple[float, float], FrameMap]]


def site_arenas(experiment: dict[str, Any] | None) -> SiteArenas:
    """Return each site's arena (width, height, m) and arena-to-swarm map, from run.json.

    run.json's ``arenas`` (``site: {arena_m, frame_map}``) as the runner wrote them; a run
    folder without them (bags from elsewhere, older runs) gets none: its states are drawn
    and measured as recorded.
    """
    result: SiteArenas = {}
    for site, entry in ((experiment or {}).get('arenas') or {}).items():
        try:
            width, height = (float(v) for v in entry['arena_m'])
            frame_map = FrameMap.from_values(entry['frame_map'])
        except (KeyError, TypeError, ValueError) as error:
            raise AnalysisError(f'run.json: arenas.{site}: {error}') from None
        result[site] = ((width, height), frame_map)
    return result


def inside_arena(run: Run, experiment: dict[str, Any] | None,
                 arenas: SiteArenas) -> dict[str, Any]:
    """Per site, whether its robots' bodies stayed inside its arena (``arena_clearance``)."""
    testbeds = {site.get('name'): site.get('testbed')
                for site in (experiment or {}).get('sites', [])}
    return {site: arena_clearance(run.sites[site], arena, BODY_FOOTPRINTS[testbeds[site]])
            for site, (arena, _) in arenas.items()
            if site in run.sites and testbeds.get(site) in BODY_FOOTPRINTS}


def clearances(run: Run, experiment: dict[str, Any] | None) -> dict[str, Any]:
    """Body clearance per site from its states (``body_clearance``), bodies by testbed.

    The testbed of each site comes from run.json (what the runner started); a run folder
    without it (bags from elsewhere) gets none, rather than bodies guessed.
    """
    if not experiment:
        return {}
    result = {}
    for site in experiment.get('sites', []):
        name, testbed = site.get('name'), site.get('testbed')
        if name in run.sites and testbed in BODY_FOOTPRINTS:
            result[name] = body_clearance(run.sites[name], BODY_FOOTPRINTS[testbed])
    return result


def write_report(run: Run, summary: dict[str, Any], figures: list[pathlib.Path],
                 arenas: dict[str, Any] | None = None) -> pathlib.Path:
    """Write ``report.html`` of ``run`` from its summary and figure files; return its path.

    ``arenas``: the sites' arena outlines in the swarm frame; the replay draws the box round
    them (default: the paper's 3 x 3 m).
    """
    rows = trajectories(run.frames)
    corners = np.concatenate(list(arenas.values())) if arenas else None
    box = (0.0, 0.0, 3.0, 3.0) if corners is None else (
        *(float(v) for v in corners.min(axis=0)), *(float(v) for v in corners.max(axis=0)))
    replay = None if rows is None else replay_data(
        rows, run.leader_path_in_swarm(), site_colors(rows.sites), arena=box)
    page = build_report(summary, {p.stem: p.read_bytes() for p in figures}, replay)
    path = run.path / 'report.html'
    path.write_text(page, encoding='utf-8')
    return path


def format_summary(summary: dict[str, Any]) -> str:
    """Return a few human lines: delays per direction and the final swarm metrics."""
    lines = []
    for direction, entry in summary['delay'].items():
        mean = entry['mean_s']
        lines.append(
            f'{direction}: {entry["received"]} received, {entry["lost"]} lost, sent '
            f'{entry["sent"] if entry["sent"] is not None else "?"}, delay mean '
            + ('n/a' if mean is None else
               f'{mean * 1e3:.2f} ms p95 {entry["p95_s"] * 1e3:.2f} ms '
               f'max {entry["max_s"] * 1e3:.2f} ms'))
    final = summary.get('final', {})
    parts = [f'{k} {v:.3f}' for k, v in final.items() if v is not None and k != 'robots']
    lines.append(f'final swarm ({int(final.get("robots") or 0)} robots): ' + ', '.join(parts))
    return '\n'.join(lines)


def main(argv: list[str] | None = None) -> int:
    """Command-line entry point of ``analyze``."""
    parser = argparse.ArgumentParser(
        prog='analyze', description='Remake the figures and summary.json of a run folder.')
    parser.add_argument('run_dir', type=pathlib.Path, help='run folder (bags/, links/)')
    parser.add_argument('--view', default=None,
                        help="site whose view of the swarm to draw (default: the leader's)")
    args = parser.parse_args(argv)
    try:
        summary = analyze(args.run_dir, view=args.view)
    except ExperimentError as error:
        print(f'analyze: {error}', file=sys.stderr)
        return 1
    print(format_summary(summary))
    print(f'analyze: wrote {args.run_dir / "summary.json"}, {args.run_dir / "report.html"} '
          'and ' + ', '.join(summary['figures']))
    return 0


if __name__ == '__main__':
    sys.exit(main())
