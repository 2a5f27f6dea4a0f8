"""Fusion of one robot's measurements from several cameras."""

from __future__ import annotations

import math

import numpy as np
from overhead_tracker.fusion import fuse
from overhead_tracker.measurement import RobotMeasurement
import pytest


def m(robot_id, t, x, y, sigma, theta=0.0, theta_sigma=0.01, camera='a'):
    return RobotMeasurement(robot_id=robot_id, t=t, position=np.array([x, y]),
                            position_cov=np.eye(2) * sigma ** 2, theta=theta,
                            theta_var=theta_sigma ** 2, cameras=(camera,))


def no_velocity(robot_id):
    return None


def test_one_measurement_per_robot_weighted_by_information():
    fused = fuse([m(1, 1.0, 0.0, 0.0, 1e-3, camera='a'), m(1, 1.0, 3e-3, 0.0, 2e-3, camera='b'),
                  m(2, 1.0, 1.0, 1.0, 1e-3)], 1.0, no_velocity)
    assert [f.robot_id for f in fused] == [1, 2]
    # Weights 1/1 and 1/4: (0 * 1 + 3 * 0.25) / 1.25 = 0.6 mm.
    assert fused[0].position[0] == pytest.approx(0.6e-3)
    assert fused[0].position_cov[0, 0] == pytest.approx(1.0 / (1e6 + 0.25e6))
    assert fused[0].cameras == ('a', 'b')


def test_heading_is_averaged_on_the_circle():
    fused = fuse([m(1, 0.0, 0, 0, 1e-3, theta=math.pi - 0.1),
                  m(1, 0.0, 0, 0, 1e-3, theta=-math.pi + 0.1)], 0.0, no_velocity)
    assert abs(fused[0].theta) == pytest.approx(math.pi)


def test_older_measurements_are_moved_to_the_common_time_with_the_velocity():
    velocity = (np.array([0.5, 0.0]), np.eye(2) * 1e-4)
    fused = fuse([m(1, 0.98, 0.49, 0.0, 1e-3), m(1, 1.0, 0.5, 0.0, 1e-3)], 1.0,
                 lambda robot_id: velocity)
    assert fused[0].t == 1.0
    assert fused[0].position[0] == pytest.approx(0.5, abs=1e-9)
    # The moved measurement is less certain, so it weighs less than the current one.
    assert fused[0].position_cov[0, 0] > 0.5e-6


def test_no_measurements_give_nothing():
    assert fuse([], 0.0, no_velocity) == []
