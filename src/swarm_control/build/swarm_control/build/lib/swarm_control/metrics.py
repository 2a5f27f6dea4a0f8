"""Swarm metrics from arrays: speed spread, distance to the leader, closest pair.

Pure module, used by the tests of the paper's claims, ``simulate`` and the experiment tools
(``swarm_experiments``). Units are those of the arrays given (model units or arena metres).
The signatures are part of the package's public interface (see README).
"""

from __future__ import annotations

from dataclasses import dataclass
import math

import numpy as np
import numpy.typing as npt
from scipy.spatial import cKDTree
from swarm_control.errors import MetricsError

FloatArray = npt.NDArray[np.float64]


def _points(name: str, values: FloatArray) -> FloatArray:
    array = np.asarray(values, dtype=np.float64)
    if array.ndim != 2 or array.shape[1] != 2:
        raise MetricsError(f'{name} must have shape (N, 2), got {array.shape}')
    return array


def speeds(velocities: FloatArray) -> FloatArray:
    """Return |v| of each robot, shape (N,)."""
    v = _points('velocities', velocities)
    return np.hypot(v[:, 0], v[:, 1])


def speed_spread(velocities: FloatArray) -> tuple[float, float]:
    """Return (std, max - min) of the speeds |v| of the given robots (0, 0 for none)."""
    s = speeds(velocities)
    if s.size == 0:
        return 0.0, 0.0
    return float(s.std()), float(s.max() - s.min())


def leader_distances(positions: FloatArray, leader_position: FloatArray) -> tuple[float, float]:
    """Return (mean, max) distance of the given robots to the leader (0, 0 for none)."""
    p = _points('positions', positions)
    leader = np.asarray(leader_position, dtype=np.float64)
    if leader.shape != (2,):
        raise MetricsError(f'leader_position must have shape (2,), got {leader.shape}')
    if p.shape[0] == 0:
        return 0.0, 0.0
    distances = np.hypot(p[:, 0] - leader[0], p[:, 1] - leader[1])
    return float(distances.mean()), float(distances.max())


def closest_pair_distance(positions: FloatArray) -> float:
    """Return the smallest distance between two robots (+inf for fewer than two)."""
    p = _points('positions', positions)
    if p.shape[0] < 2:
        return math.inf
    distances, _ = cKDTree(p).query(p, k=2)
    return float(distances[:, 1].min())


@dataclass(frozen=True)
class SwarmMetrics:
    """The paper's figures of merit at one instant.

    Attributes:
        speed_mean: Mean follower speed.
        speed_std: Standard deviation of follower speeds.
        speed_range: Max minus min follower speed.
        leader_speed: The leader's speed (nan without a leader).
        leader_distance_mean: Mean follower distance to the leader (nan without a leader).
        leader_distance_max: Max follower distance to the leader (nan without a leader).
        closest_pair: Smallest distance between any two robots, the leader included.

    """

    speed_mean: float
    speed_std: float
    speed_range: float
    leader_speed: float
    leader_distance_mean: float
    leader_distance_max: float
    closest_pair: float


def swarm_metrics(positions: FloatArray, velocities: FloatArray,
                  leader_index: int | None) -> SwarmMetrics:
    """Compute SwarmMetrics of robots (N, 2); row ``leader_index`` is the leader (or None)."""
    p = _points('positions', positions)
    v = _points('velocities', velocities)
    if v.shape != p.shape:
        raise MetricsError(f'velocities {v.shape} and positions {p.shape} differ')
    followers = np.ones(p.shape[0], dtype=bool)
    if leader_index is not None:
        if not 0 <= leader_index < p.shape[0]:
            raise MetricsError(f'leader_index {leader_index} out of range for {p.shape[0]}')
        followers[leader_index] = False
    follower_speeds = speeds(v[followers])
    std, spread = speed_spread(v[followers])
    if leader_index is None:
        leader_speed = mean_distance = max_distance = math.nan
    else:
        leader_speed = float(np.hypot(*v[leader_index]))
        mean_distance, max_distance = leader_distances(p[followers], p[leader_index])
    return SwarmMetrics(
        speed_mean=float(follower_speeds.mean()) if follower_speeds.size else 0.0,
        speed_std=std, speed_range=spread, leader_speed=leader_speed,
        leader_distance_mean=mean_distance, leader_distance_max=max_distance,
        closest_pair=closest_pair_distance(p))


def metrics_over_time(positions: FloatArray, velocities: FloatArray,
                      leader_index: int | None) -> dict[str, FloatArray]:
    """Return each SwarmMetrics field as an array over the S samples of (S, N, 2) trajectories."""
    if positions.ndim != 3 or positions.shape != velocities.shape:
        raise MetricsError(
            f'trajectories must both have shape (S, N, 2), got {positions.shape} and '
            f'{velocities.shape}')
    samples = [swarm_metrics(p, v, leader_index) for p, v in zip(positions, velocities)]
    names = SwarmMetrics.__dataclass_fields__.keys()
    return {name: np.array([getattr(sample, name) for sample in samples]) for name in names}
