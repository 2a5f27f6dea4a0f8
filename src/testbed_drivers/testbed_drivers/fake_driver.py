"""The ``fake`` driver: differential-drive robots simulated in memory, always connected.

Pure module. It exercises the driver node (watchdog, status, feedback states) without any
hardware or fake device: every ``send`` integrates each robot over the time since the last
one with the wheel speeds it had, then applies the new ones. Its self-reports are the exact
simulated poses.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
import math
import threading
import time

from swarm_msgs_py.kinematics import (clamp_wheels, differential_to_body, Pose, step_unicycle,
                                      to_differential)

from testbed_drivers.errors import DriverConfigError
from testbed_drivers.registry import Actuation, DriverConfig, Feedback, LinkState


class FakeDriver:
    """In-memory differential-drive robots with Khepera III limits."""

    name = 'fake'
    actuation_names = ('left_mps', 'right_mps')

    def __init__(self, config: DriverConfig,
                 clock: Callable[[], float] = time.monotonic) -> None:
        """Place the robots at ``config.initial_poses`` (or in a row) and stand still."""
        if config.initial_poses and len(config.initial_poses) != len(config.robot_ids):
            raise DriverConfigError(
                f'{len(config.initial_poses)} initial poses for {len(config.robot_ids)} robots')
        self._config = config
        self._clock = clock
        self._lock = threading.Lock()
        self._poses = {
            robot_id: Pose(*config.initial_poses[k]) if config.initial_poses
            else Pose(0.3 * k, 0.0, 0.0)
            for k, robot_id in enumerate(config.robot_ids)}
        self._wheels = {robot_id: (0.0, 0.0) for robot_id in config.robot_ids}
        self._last_s = clock()
        self.sends = 0

    def connect(self) -> None:
        """Nothing to connect."""

    def close(self) -> None:
        """Stop every robot."""
        self.send(dict.fromkeys(self._poses))

    def convert(self, robot_id: int, vx: float, vy: float, theta: float) -> Actuation:
        """Return (left, right) wheel speeds, m/s."""
        return to_differential(vx, vy, theta, self._config.differential, self._config.tracking)

    def _advance(self) -> None:
        now = self._clock()
        dt = max(0.0, now - self._last_s)
        self._last_s = now
        axle = self._config.differential.axle_length_m
        for robot_id, (left, right) in self._wheels.items():
            forward, yaw_rate = differential_to_body(left, right, axle)
            self._poses[robot_id] = step_unicycle(self._poses[robot_id], forward, yaw_rate, dt)

    def send(self, actuations: Mapping[int, Actuation | None]) -> None:
        """Integrate up to now, then apply the new wheel speeds (clamped to the limit)."""
        limit = self._config.differential.max_wheel_speed_mps
        with self._lock:
            self._advance()
            for robot_id, actuation in actuations.items():
                if robot_id in self._wheels:
                    self._wheels[robot_id] = (
                        (0.0, 0.0) if actuation is None
                        else clamp_wheels(actuation[0], actuation[1], limit))
            self.sends += 1

    def relay_fixes(self, fixes: Mapping[int, tuple[float, float, float, float]]) -> None:
        """Ignore fixes: the fake robots know their pose."""

    def link(self, robot_id: int) -> LinkState:
        """Report the link: always connected for a robot of this driver."""
        return LinkState(connected=robot_id in self._poses)

    def feedback(self) -> Mapping[int, Feedback]:
        """Return every robot's simulated pose and velocity, now."""
        with self._lock:
            self._advance()
            now = self._last_s
            axle = self._config.differential.axle_length_m
            reports = {}
            for robot_id, pose in self._poses.items():
                forward, _ = differential_to_body(*self._wheels[robot_id], axle)
                reports[robot_id] = Feedback(
                    pose.x, pose.y, pose.theta, forward * math.cos(pose.theta),
                    forward * math.sin(pose.theta), now)
            return reports

    def wheels(self, robot_id: int) -> tuple[float, float]:
        """Return the wheel speeds last applied to ``robot_id`` (tests)."""
        with self._lock:
            return self._wheels[robot_id]

    def diagnostics(self) -> Mapping[str, int]:
        """Return the number of sends."""
        return {'sends': self.sends}
