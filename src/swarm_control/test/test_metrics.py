"""Swarm metrics on hand-made arrays."""

import math

import numpy as np
import pytest
from swarm_control import metrics
from swarm_control.errors import MetricsError


def test_speed_spread_leader_distances_and_closest_pair():
    velocities = np.array([[3.0, 4.0], [0.0, 1.0], [0.0, 3.0]])
    std, spread = metrics.speed_spread(velocities)
    assert std == pytest.approx(np.std([5.0, 1.0, 3.0]))
    assert spread == pytest.approx(4.0)
    positions = np.array([[0.0, 0.0], [3.0, 4.0], [3.0, 4.5]])
    assert metrics.leader_distances(positions, np.array([0.0, 0.0])) == pytest.approx(
        (np.mean([0.0, 5.0, math.hypot(3, 4.5)]), math.hypot(3, 4.5)))
    assert metrics.closest_pair_distance(positions) == pytest.approx(0.5)
    assert metrics.closest_pair_distance(positions[:1]) == math.inf


def test_swarm_metrics_excludes_the_leader_from_follower_figures():
    positions = np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 2.0]])
    velocities = np.array([[9.0, 0.0], [1.0, 0.0], [0.0, 1.0]])
    m = metrics.swarm_metrics(positions, velocities, leader_index=0)
    assert (m.speed_mean, m.speed_std, m.speed_range) == (1.0, 0.0, 0.0)
    assert m.leader_speed == 9.0
    assert (m.leader_distance_mean, m.leader_distance_max) == (1.5, 2.0)
    assert m.closest_pair == 1.0
    no_leader = metrics.swarm_metrics(positions, velocities, leader_index=None)
    assert math.isnan(no_leader.leader_distance_max)
    assert no_leader.speed_range == 8.0


def test_metrics_over_time_and_errors():
    positions = np.zeros((4, 3, 2))
    positions[:, :, 0] = np.arange(3)
    velocities = np.ones((4, 3, 2))
    series = metrics.metrics_over_time(positions, velocities, leader_index=1)
    assert series['closest_pair'].shape == (4,)
    assert (series['leader_distance_max'] == 1.0).all()
    with pytest.raises(MetricsError, match=r'shape \(S, N, 2\)'):
        metrics.metrics_over_time(positions, velocities[:2], None)
    with pytest.raises(MetricsError, match='out of range'):
        metrics.swarm_metrics(positions[0], velocities[0], leader_index=3)
    with pytest.raises(MetricsError, match=r'must have shape \(N, 2\)'):
        metrics.speeds(np.zeros(3))
