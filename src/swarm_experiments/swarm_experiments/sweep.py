"""A sweep's points and its ``sweep.json``: every point kept, a failed one named with its reason.

Pure module (no rclpy, no namespaces): ``netem.run_sweep`` runs the points and hands each
run's summary (or its error) here; ``figures.plot_sweep`` draws the result, failed points
included.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
import math
from typing import Any

# The long-path grid (issue 19): one-way delays up to 600 ms, losses up to 10 %.
DEFAULT_DELAYS_MS = (0.0, 100.0, 250.0, 400.0, 500.0, 600.0)
DEFAULT_LOSSES_PERCENT = (0.0, 5.0, 10.0)
# Below this leader speed (m/s) the speed ratio means nothing (the leader stands still).
MIN_LEADER_SPEED = 0.01
# Settled metrics a point needs to be drawn; without them the point failed.
REQUIRED_METRICS = ('leader_distance_mean', 'speed_std')


def point_name(delay_ms: float, loss_percent: float) -> str:
    """Return the run folder name of a point, e.g. ``delay250ms_loss5pct``."""
    return f'delay{delay_ms:g}ms_loss{loss_percent:g}pct'


def speed_ratio(settled: Mapping[str, Any]) -> float | None:
    """Return the followers' mean speed over the leader's, or None when undefined."""
    followers, leader = settled.get('speed_mean'), settled.get('leader_speed')
    if followers is None or leader is None or leader < MIN_LEADER_SPEED:
        return None
    return float(followers) / float(leader)


def contacts(summary: Mapping[str, Any]) -> dict[str, Any] | None:
    """Return the run's body contacts over every site, or None when none were recorded.

    ``contacts``, ``pair_contacts``, ``wall_contacts``: episodes summed over the sites;
    ``min_clearance_m``: the smallest body-to-body clearance any site saw (None if never
    measured).
    """
    per_site = summary.get('contacts') or {}
    if not per_site:
        return None
    total: dict[str, Any] = {}
    for key in ('contacts', 'pair_contacts', 'wall_contacts'):
        total[key] = sum(int(values.get(key) or 0) for values in per_site.values())
    clearances = [float(v) for values in per_site.values()
                  if (v := values.get('min_clearance_m')) not in (None, '')]
    finite = [c for c in clearances if math.isfinite(c)]
    total['min_clearance_m'] = min(finite) if finite else None
    return total


def sweep_point(delay_ms: float, loss_percent: float, jitter_ms: float,
                summary: Mapping[str, Any] | None = None,
                error: str | None = None) -> dict[str, Any]:
    """Return one point of ``sweep.json`` from its run's summary, or from the error it ended in.

    A point is ``failed`` (with ``reason``) when its run raised, or when the run gave no
    settled distance to the leader or speed spread (e.g. the sites never linked); it is kept
    either way, so the figure and the file show it.
    """
    point: dict[str, Any] = {'run': point_name(delay_ms, loss_percent), 'delay_ms': delay_ms,
                             'loss_percent': loss_percent, 'jitter_ms': jitter_ms}
    settled: Mapping[str, Any] = {} if summary is None else summary.get('settled') or {}
    reason = error
    if reason is None and summary is None:
        reason = 'no summary'
    if reason is None:
        missing = [key for key in REQUIRED_METRICS if settled.get(key) is None]
        if missing:
            reason = f'the run gave no settled {", ".join(missing)} (did the sites link?)'
    point['status'] = 'ok' if reason is None else 'failed'
    if reason is not None:
        point['reason'] = reason
    point['settled'] = dict(settled)
    point['speed_ratio'] = speed_ratio(settled)
    point['contacts'] = None if summary is None else contacts(summary)
    # The closest robots with every site where it was (the settled figures see peers late).
    point['same_time'] = None if summary is None else summary.get('same_time')
    if summary is not None:
        point['delay'] = summary.get('delay', {})
    return point


def sweep_document(points: Sequence[Mapping[str, Any]], duration_s: float,
                   delays_ms: Sequence[float], losses_percent: Sequence[float]
                   ) -> dict[str, Any]:
    """Return ``sweep.json``: the grid, every point so far, and the failed ones by name."""
    return {'duration_s': duration_s, 'delays_ms': list(delays_ms),
            'losses_percent': list(losses_percent),
            'points': [dict(p) for p in points],
            'failed': {p['run']: p['reason'] for p in points if p['status'] == 'failed'}}


def point_value(point: Mapping[str, Any], key: str) -> float | None:
    """Return a point's value of ``key``: ``speed_ratio``, ``contacts`` or a settled metric."""
    if key == 'speed_ratio':
        value = point.get('speed_ratio')
    elif key == 'contacts':
        value = (point.get('contacts') or {}).get('contacts')
    else:
        value = (point.get('settled') or {}).get(key)
    return None if value is None else float(value)


def sweep_series(points: Sequence[Mapping[str, Any]], key: str
                 ) -> dict[float, tuple[list[float], list[float | None], list[float]]]:
    """Per loss rate: the delays, the values of ``key`` and the delays of failed points.

    Points are sorted by delay; a failed point is never among the values (it gets no line
    vertex) but always among the failed delays, so the figure marks it.
    """
    series: dict[float, tuple[list[float], list[float | None], list[float]]] = {}
    for point in sorted(points, key=lambda p: (float(p['loss_percent']), float(p['delay_ms']))):
        delays, values, failed = series.setdefault(float(point['loss_percent']), ([], [], []))
        if point.get('status') == 'failed':
            failed.append(float(point['delay_ms']))
        else:
            delays.append(float(point['delay_ms']))
            values.append(point_value(point, key))
    return series
