"""Fusion of one robot's measurements from several cameras into one, before the filter.

Pure module. Measurements of the same robot in one fusion step (cameras whose frames were
taken within a frame period of each other) are moved to the step's common time with the
robot's filtered velocity, then combined by their information (inverse covariance): one
measurement per robot, so no duplicates, and since each camera's weight fades out towards its
image border (measurement.MeasurementSettings.border_feather_px), no jump where views overlap.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
import math

import numpy as np
import numpy.typing as npt

from overhead_tracker.measurement import RobotMeasurement
from swarm_msgs_py.angles import wrap_angle

FloatArray = npt.NDArray[np.float64]
# Velocity (2,) and its covariance (2, 2) of a robot by id, or None when it is not tracked.
VelocityLookup = Callable[[int], tuple[FloatArray, FloatArray] | None]


def fuse(measurements: Sequence[RobotMeasurement], t: float,
         velocity_of: VelocityLookup) -> list[RobotMeasurement]:
    """Combine measurements per robot at the common time ``t``; sorted by robot id.

    Args:
        measurements: Measurements of this step, any number per robot.
        t: The step's time, s (normally the newest frame's capture time).
        velocity_of: Filtered velocity of a robot, to move older measurements to ``t``.

    """
    by_id: dict[int, list[RobotMeasurement]] = {}
    for measurement in measurements:
        by_id.setdefault(measurement.robot_id, []).append(measurement)
    fused: list[RobotMeasurement] = []
    for robot_id in sorted(by_id):
        group = by_id[robot_id]
        if len(group) == 1 and group[0].t == t:
            fused.append(group[0])     # one camera saw it: nothing to combine
            continue
        velocity = velocity_of(robot_id) if any(m.t != t for m in group) else None
        information = np.zeros((2, 2))
        weighted = np.zeros(2)
        sin_sum = cos_sum = weight_sum = 0.0
        cameras: list[str] = []
        for m in group:
            dt = t - m.t
            position, covariance = m.position, m.position_cov
            if velocity is not None and dt != 0.0:
                # Moved to the common time; the velocity's uncertainty grows with the shift.
                position = position + velocity[0] * dt
                covariance = covariance + velocity[1] * dt * dt
            inverse = np.linalg.inv(covariance)
            information += inverse
            weighted += inverse @ position
            weight = 1.0 / m.theta_var
            sin_sum += weight * math.sin(m.theta)
            cos_sum += weight * math.cos(m.theta)
            weight_sum += weight
            cameras.extend(m.cameras)
        covariance = np.asarray(np.linalg.inv(information), dtype=np.float64)
        fused.append(RobotMeasurement(
            robot_id=robot_id, t=t, position=covariance @ weighted, position_cov=covariance,
            theta=wrap_angle(math.atan2(sin_sum, cos_sum)), theta_var=1.0 / weight_sum,
            cameras=tuple(cameras)))
    return fused
