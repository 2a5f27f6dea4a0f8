"""The whole swarm at an instant (a frame) and over time (fixed rows), with its metrics.

Pure module (no rclpy, no bags): the runner's progress line and the analysis of a recorded run
both join the latest matrix of each site into one ``SwarmFrame`` and measure it with
``swarm_control.metrics``.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass
import math

import numpy as np
import numpy.typing as npt
from swarm_control import metrics as control_metrics
from swarm_msgs_py.state_matrix import SiteStates

FloatArray = npt.NDArray[np.float64]


def finite_or_none(value: float | None) -> float | None:
    """Return ``value``, or None when it is None, NaN or infinite (JSON has no NaN)."""
    return None if value is None or not math.isfinite(value) else value


@dataclass(frozen=True)
class SwarmFrame:
    """The whole swarm at one instant as one site saw it.

    Attributes:
        time_s: Seconds since the start of the record.
        sites: Site of each robot, shape (N,).
        ids: Robot ids, shape (N,).
        positions: Arena positions, (N, 2), m.
        velocities: Arena velocities, (N, 2), m/s.
        leader: Index of the leader robot, or None when no site reported one.

    """

    time_s: float
    sites: tuple[str, ...]
    ids: npt.NDArray[np.int32]
    positions: FloatArray
    velocities: FloatArray
    leader: int | None


def merge_frame(time_s: float, latest: Iterable[SiteStates]) -> SwarmFrame:
    """Join the latest matrix of each site into one frame (sites in the given order)."""
    states = list(latest)
    sites: list[str] = []
    leader = None
    offset = 0
    for s in states:
        sites.extend([s.site] * s.count)
        if s.leader_index is not None and leader is None:
            leader = offset + s.leader_index
        offset += s.count
    if not states:
        empty = np.zeros((0, 2))
        return SwarmFrame(time_s, (), np.zeros(0, dtype=np.int32), empty, empty, None)
    return SwarmFrame(
        time_s, tuple(sites), np.concatenate([s.ids for s in states]),
        np.concatenate([s.positions for s in states]),
        np.concatenate([s.velocities for s in states]), leader)


def swarm_metrics(frame: SwarmFrame) -> dict[str, float | None]:
    """Return the paper's figures of merit of one frame (``swarm_control.metrics``), JSON-ready.

    Returns:
        The SwarmMetrics fields (speeds in m/s, distances in m) plus ``robots``; a metric
        that does not exist for this frame (no leader, fewer than two robots) is None.

    """
    result: dict[str, float | None] = {'robots': float(len(frame.sites))}
    if not frame.sites:
        return result
    metrics = control_metrics.swarm_metrics(frame.positions, frame.velocities, frame.leader)
    for name in control_metrics.SwarmMetrics.__dataclass_fields__:
        result[name] = finite_or_none(float(getattr(metrics, name)))
    return result


def closest_within_sites(frame: SwarmFrame) -> float | None:
    """Return the closest two robots of one site in ``frame``, centre to centre, m.

    Robots of different sites share the swarm frame but not a floor: only a pair of one
    site can touch. None when no site has two robots in the frame.
    """
    sites = np.asarray(frame.sites)
    closest = math.inf
    for site in set(frame.sites):
        points = frame.positions[sites == site]
        if len(points) > 1:
            gaps = np.hypot(*(points[:, None] - points[None, :]).transpose(2, 0, 1))
            closest = min(closest, float(gaps[~np.eye(len(points), dtype=bool)].min()))
    return None if closest == math.inf else closest


@dataclass(frozen=True)
class Trajectories:
    """The swarm as fixed rows over time, for the figures.

    Attributes:
        times: Sample times, (S,), s since the start of the record.
        sites: Site of each robot, length N.
        ids: Robot ids, (N,).
        positions: (S, N, 2), m.
        velocities: (S, N, 2), m/s.
        leader_index: Row of the leader, or None.

    """

    times: FloatArray
    sites: tuple[str, ...]
    ids: npt.NDArray[np.int32]
    positions: FloatArray
    velocities: FloatArray
    leader_index: int | None


def trajectories(frames: list[SwarmFrame]) -> Trajectories | None:
    """Rows for every robot the record holds, from the first frame by which all were seen.

    Frames before every robot is known (the bridge connecting) are left out. A robot missing
    from a later frame (a tracker losing its tag for a while) keeps its last reported state,
    as the controller's latest-state view does. Rows are ordered by site (as in the frames)
    and id. None when there is no robot.
    """
    keys: list[tuple[str, int]] = []
    leader_key = None
    for frame in frames:
        for k, key in enumerate(zip(frame.sites, frame.ids.tolist())):
            if key not in keys:
                keys.append(key)
            if frame.leader == k:
                leader_key = key
    if not keys:
        return None
    site_order = list(dict.fromkeys(site for site, _ in keys))
    keys.sort(key=lambda key: (site_order.index(key[0]), key[1]))
    latest: dict[tuple[str, int], tuple[FloatArray, FloatArray]] = {}
    rows: list[tuple[float, FloatArray, FloatArray]] = []
    for frame in frames:
        for k, key in enumerate(zip(frame.sites, frame.ids.tolist())):
            latest[key] = (frame.positions[k], frame.velocities[k])
        if all(key in latest for key in keys):
            rows.append((frame.time_s, np.array([latest[key][0] for key in keys]),
                         np.array([latest[key][1] for key in keys])))
    if not rows:
        return None
    return Trajectories(
        times=np.array([r[0] for r in rows]), sites=tuple(site for site, _ in keys),
        ids=np.array([rid for _, rid in keys], dtype=np.int32),
        positions=np.stack([r[1] for r in rows]), velocities=np.stack([r[2] for r in rows]),
        leader_index=None if leader_key is None else keys.index(leader_key))
