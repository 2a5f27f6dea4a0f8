"""Experiments beyond the paper: the two sites in network namespaces, an impaired path between.

The kernel here has no ``tc netem``; swarm_testing's ``impair`` module stands in for it (a
userspace relay between a TUN device in each namespace: delay, jitter, loss). UCLA runs in one
namespace, UC in the other; only the bridge's TCP crosses the relay. Needs root.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import asdict
import json
import pathlib
import sys
import time
from typing import Any, TextIO

from swarm_experiments.analysis import load_run
from swarm_experiments.analyze import write_report
from swarm_experiments.errors import ExperimentError
from swarm_experiments.experiment import run_sites
from swarm_experiments.figures import plot_sweep
from swarm_experiments.progress import run_progress
from swarm_experiments.sites import experiment_sites
from swarm_experiments.sweep import point_name, sweep_document, sweep_point
from swarm_testing.impair import ImpairError, Impairment, NetnsPair, TunRelay

# The namespaces' addresses on the impaired path (one /24, as swarm_testing.impair sets it up).
UCLA_ADDRESS = '10.231.0.1'
UC_ADDRESS = '10.231.0.2'
BRIDGE_PORT = 9540
# A sweep point's wall time beyond its duration before one is measured: start-up (the sites
# linking), the ordered stop and the analysis, s.
POINT_OVERHEAD_S = 25.0


def run_netem(out: pathlib.Path, duration_s: float, domain_base: int, delay_ms: float,
              jitter_ms: float, loss_percent: float, *, progress: bool = True,
              seed: int | None = 1, stream: TextIO = sys.stdout,
              progress_prefix: Callable[[], str] | None = None) -> dict[str, Any]:
    """Run experiment 2 with each site in its own namespace and the path impaired.

    Args:
        out: The run folder.
        duration_s: Run length, s.
        domain_base: Sites use ROS domains base+1 and base+2.
        delay_ms: One-way delay added each direction, ms.
        jitter_ms: Uniform jitter on that delay, +- ms.
        loss_percent: Packet loss each direction, %.
        progress: Show the progress line.
        seed: Seed of the relay's jitter and loss draws.
        stream: Where progress and the summary go.

    Returns:
        The run's summary.

    Raises:
        ExperimentError: Not root, the namespaces or relay could not be made, or the run failed.

    """
    try:
        impairment = Impairment(delay_s=delay_ms / 1e3, jitter_s=jitter_ms / 1e3,
                                loss=loss_percent / 100.0)
        with NetnsPair('swx') as pair, TunRelay(pair.ns_a, pair.ns_b, UCLA_ADDRESS, UC_ADDRESS,
                                                impairment, seed) as relay:
            sites = experiment_sites('netem', domain_base, BRIDGE_PORT, server_host=UC_ADDRESS,
                                     netns=(pair.ns_a, pair.ns_b))
            extra = {'impairment': {'delay_ms': delay_ms, 'jitter_ms': jitter_ms,
                                    'loss_percent': loss_percent, 'seed': seed,
                                    'namespaces': [pair.ns_a, pair.ns_b],
                                    'addresses': [UCLA_ADDRESS, UC_ADDRESS]}}
            summary = run_sites(sites, out, duration_s, experiment='netem', extra=extra,
                                progress=progress, stream=stream,
                                progress_prefix=progress_prefix)
            # Packets the relay forwarded and dropped, per direction (a_to_b: UCLA to UC),
            # kept beside the bags so that analyze keeps them in a remade summary.
            summary['relay'] = {direction: asdict(counts)
                                for direction, counts in relay.stats().items()}
            (out / 'relay.json').write_text(json.dumps(summary['relay'], indent=2) + '\n')
            (out / 'summary.json').write_text(json.dumps(summary, indent=2) + '\n')
            write_report(load_run(out), summary,
                         [out / figure for figure in summary['figures']])
            return summary
    except ImpairError as error:
        raise ExperimentError(f'network impairment: {error}') from None


def run_sweep(out: pathlib.Path, duration_s: float, domain_base: int,
              delays_ms: Sequence[float], losses_percent: Sequence[float], *,
              jitter_fraction: float = 0.1, progress: bool = True,
              stream: TextIO = sys.stdout) -> list[dict[str, Any]]:
    """Run ``run_netem`` for every delay and loss; write ``sweep.json``; return the points.

    Each point's jitter is ``jitter_fraction`` of its delay. A point that fails is kept with
    its reason (``sweep.sweep_point``) and the sweep goes on. ``sweep.json`` and
    ``sweep.png`` are rewritten after every point, so an interrupted sweep leaves both.
    The progress line starts with the sweep's bar: points done and the time left.
    """
    grid = [(loss, delay) for loss in losses_percent for delay in delays_ms]
    if not grid:
        raise ExperimentError('sweep: no point (give at least one delay and one loss)')
    out.mkdir(parents=True, exist_ok=True)
    points: list[dict[str, Any]] = []
    document: dict[str, Any] = {}
    walls: list[float] = []
    point_started = time.monotonic()

    def bar() -> str:
        estimate = sum(walls) / len(walls) if walls else duration_s + POINT_OVERHEAD_S
        return 'sweep ' + run_progress(len(points), len(grid),
                                       time.monotonic() - point_started, estimate)

    for loss, delay in grid:
        name = point_name(delay, loss)
        point_started = time.monotonic()
        stream.write(f'sweep: {name} | {bar()}\n')
        jitter = delay * jitter_fraction
        try:
            summary = run_netem(out / name, duration_s, domain_base, delay, jitter, loss,
                                progress=progress, stream=stream, progress_prefix=bar)
        except ExperimentError as error:
            point = sweep_point(delay, loss, jitter, error=str(error))
        else:
            point = sweep_point(delay, loss, jitter, summary)
        walls.append(time.monotonic() - point_started)
        if point['status'] == 'failed':
            stream.write(f'sweep: {name} failed: {point["reason"]}\n')
        points.append(point)
        document = sweep_document(points, duration_s, delays_ms, losses_percent)
        (out / 'sweep.json').write_text(json.dumps(document, indent=2) + '\n')
        plot_sweep(points, out / 'sweep.png')
    stream.write(f'sweep: {run_progress(len(points), len(grid), 0.0, 1.0)}, '
                 f'{len(document["failed"])} failed\n')
    return points
