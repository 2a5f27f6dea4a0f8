"""Per-robot filters: a kinematic Kalman filter for position, and one for the wrapped heading.

Pure module. Times are seconds on one clock (the frames' capture times), positions metres,
velocities m/s, headings rad in (-pi, pi]. The position filter is constant-velocity by default,
state (x, y, vx, vy) with white-acceleration process noise; ``motion_model`` =
'constant_acceleration' adds (ax, ay) with white-jerk noise, which follows turning robots with
less lag and noise (see bench/bench_tracker_pipeline.py). The heading filter's state is
(theta, omega), with the innovation wrapped. A robot not measured for ``lost_timeout_s`` is
lost: its track is dropped and it is left out of the output until it is seen again (then it
starts a fresh track), so nothing is extrapolated for longer than the timeout.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass
import math

import numpy as np
import numpy.typing as npt

from overhead_tracker.errors import TrackerError
from overhead_tracker.measurement import RobotMeasurement
from swarm_msgs_py.angles import wrap_angle

FloatArray = npt.NDArray[np.float64]
MOTION_MODELS = ('constant_velocity', 'constant_acceleration')


@dataclass(frozen=True)
class FilterSettings:
    """Tuning of the per-robot filters.

    Attributes:
        acceleration_psd: Process noise of the position filter, white-acceleration spectral
            density, m^2/s^3 (about the square of typical accelerations times a time scale).
        angular_acceleration_psd: The same for the heading, rad^2/s^3.
        motion_model: One of MOTION_MODELS.
        jerk_psd: Process noise of the constant-acceleration model, white-jerk spectral
            density, m^2/s^5.
        initial_acceleration_sigma: Acceleration uncertainty of a new track (constant
            acceleration model), m/s^2.
        initial_speed_sigma: Velocity uncertainty of a new track, m/s.
        initial_turn_rate_sigma: Turn rate uncertainty of a new track, rad/s.
        lost_timeout_s: Time without a measurement after which a robot is lost, s.
        reset_distance_m: A measurement this far from the prediction restarts the track
            (the robot was picked up and moved), m.
        gate_sigmas: A measurement beyond this Mahalanobis distance (but within the reset
            distance) is rejected as an outlier; 0 turns gating off.
        min_updates: Measurements a track needs before it is reported (its velocity needs
            two; a single one would report an assumed zero velocity).

    """

    acceleration_psd: float = 0.2
    angular_acceleration_psd: float = 20.0
    motion_model: str = 'constant_velocity'
    jerk_psd: float = 5.0
    initial_acceleration_sigma: float = 2.0
    initial_speed_sigma: float = 0.5
    initial_turn_rate_sigma: float = 3.0
    lost_timeout_s: float = 0.5
    reset_distance_m: float = 0.15
    gate_sigmas: float = 0.0
    min_updates: int = 2

    def __post_init__(self) -> None:
        """Refuse an unknown motion model."""
        if self.motion_model not in MOTION_MODELS:
            raise TrackerError(f'motion_model "{self.motion_model}" is not one of '
                               f'{MOTION_MODELS}')


@dataclass(frozen=True)
class RobotEstimate:
    """A filtered robot state at one time.

    Attributes:
        robot_id: Robot id.
        t: Time of the estimate, s.
        position: (x, y), m.
        velocity: (vx, vy), m/s.
        theta: Heading, rad.
        turn_rate: Heading rate, rad/s.
        covariance: Covariance of (x, y, vx, vy).
        theta_var: Variance of the heading, rad^2.
        age_s: Time since the last measurement, s.

    """

    robot_id: int
    t: float
    position: FloatArray
    velocity: FloatArray
    theta: float
    turn_rate: float
    covariance: FloatArray
    theta_var: float
    age_s: float


def _two_axes(matrix: FloatArray) -> FloatArray:
    """Per-axis matrix to the interleaved (x, y, vx, vy, ...) state."""
    size = matrix.shape[0]
    both = np.zeros((2 * size, 2 * size))
    both[0::2, 0::2] = matrix
    both[1::2, 1::2] = matrix
    return both


def _kinematic(dt: float, settings: FilterSettings) -> tuple[FloatArray, FloatArray]:
    """Transition and process noise of the position state over ``dt``, s."""
    if settings.motion_model == 'constant_acceleration':
        axis = np.array([[1.0, dt, dt * dt / 2.0], [0.0, 1.0, dt], [0.0, 0.0, 1.0]])
        noise = settings.jerk_psd * np.array(
            [[dt ** 5 / 20.0, dt ** 4 / 8.0, dt ** 3 / 6.0],
             [dt ** 4 / 8.0, dt ** 3 / 3.0, dt ** 2 / 2.0],
             [dt ** 3 / 6.0, dt ** 2 / 2.0, dt]])
    else:
        axis = np.array([[1.0, dt], [0.0, 1.0]])
        noise = settings.acceleration_psd * np.array([[dt ** 3 / 3.0, dt ** 2 / 2.0],
                                                      [dt ** 2 / 2.0, dt]])
    return _two_axes(axis), _two_axes(noise)


def _heading_model(dt: float, psd: float) -> tuple[FloatArray, FloatArray]:
    """Transition and white-acceleration noise of (theta, omega) over ``dt``, s."""
    transition = np.array([[1.0, dt], [0.0, 1.0]])
    noise = psd * np.array([[dt ** 3 / 3.0, dt ** 2 / 2.0], [dt ** 2 / 2.0, dt]])
    return transition, noise


class RobotTrack:
    """The filters of one robot."""

    def __init__(self, measurement: RobotMeasurement, settings: FilterSettings) -> None:
        self.robot_id = measurement.robot_id
        self.settings = settings
        self.t = measurement.t
        self.last_seen = measurement.t
        size = 6 if settings.motion_model == 'constant_acceleration' else 4
        self.state = np.zeros(size)
        self.state[:2] = measurement.position
        self.covariance = np.zeros((size, size))
        self.covariance[:2, :2] = measurement.position_cov
        self.covariance[2, 2] = self.covariance[3, 3] = settings.initial_speed_sigma ** 2
        if size == 6:
            self.covariance[4, 4] = self.covariance[5, 5] = (
                settings.initial_acceleration_sigma ** 2)
        self.heading = np.array([measurement.theta, 0.0])
        self.heading_cov = np.diag([measurement.theta_var,
                                    settings.initial_turn_rate_sigma ** 2])
        self.updates = 1
        self.rejected = 0

    def _predicted(self, t: float) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
        dt = max(t - self.t, 0.0)
        if dt == 0.0:
            return self.state, self.covariance, self.heading, self.heading_cov
        transition, noise = _kinematic(dt, self.settings)
        state = transition @ self.state
        covariance = transition @ self.covariance @ transition.T + noise
        h_transition, h_noise = _heading_model(dt, self.settings.angular_acceleration_psd)
        heading = h_transition @ self.heading
        heading[0] = wrap_angle(float(heading[0]))
        heading_cov = h_transition @ self.heading_cov @ h_transition.T + h_noise
        return state, covariance, heading, heading_cov

    def estimate(self, t: float) -> RobotEstimate:
        """Return the state predicted to ``t`` (not before the last update); no change."""
        state, covariance, heading, heading_cov = self._predicted(t)
        return RobotEstimate(robot_id=self.robot_id, t=max(t, self.t), position=state[:2].copy(),
                             velocity=state[2:4].copy(), theta=float(heading[0]),
                             turn_rate=float(heading[1]), covariance=covariance[:4, :4].copy(),
                             theta_var=float(heading_cov[0, 0]),
                             age_s=max(t - self.last_seen, 0.0))

    def update(self, measurement: RobotMeasurement) -> str:
        """Fuse a measurement; returns 'updated', 'stale', 'gated' or 'reset-needed'.

        'stale': older than the state; 'gated': beyond the Mahalanobis gate; 'reset-needed':
        farther than the reset distance from the prediction (the caller restarts the track).
        """
        if measurement.t < self.t:
            self.rejected += 1
            return 'stale'
        state, covariance, heading, heading_cov = self._predicted(measurement.t)
        innovation = measurement.position - state[:2]
        if float(np.hypot(innovation[0], innovation[1])) > self.settings.reset_distance_m:
            return 'reset-needed'
        spread = covariance[:2, :2] + measurement.position_cov
        spread_inverse = np.linalg.inv(spread)
        if self.settings.gate_sigmas > 0:
            mahalanobis = math.sqrt(max(float(innovation @ spread_inverse @ innovation), 0.0))
            if mahalanobis > self.settings.gate_sigmas:
                self.rejected += 1
                return 'gated'
        gain = covariance[:, :2] @ spread_inverse                # (n, 2)
        self.state = state + gain @ innovation
        # Joseph form: stays symmetric positive definite.
        identity_minus = np.eye(state.shape[0])
        identity_minus[:, :2] -= gain
        self.covariance = (identity_minus @ covariance @ identity_minus.T
                           + gain @ measurement.position_cov @ gain.T)
        turn = wrap_angle(measurement.theta - float(heading[0]))
        h_spread = heading_cov[0, 0] + measurement.theta_var
        h_gain = heading_cov[:, 0] / h_spread
        self.heading = heading + h_gain * turn
        self.heading[0] = wrap_angle(float(self.heading[0]))
        self.heading_cov = heading_cov - np.outer(h_gain, heading_cov[0, :])
        self.t = measurement.t
        self.last_seen = measurement.t
        self.updates += 1
        return 'updated'


class TrackSet:
    """The tracks of every robot of a site: creation, update, loss."""

    def __init__(self, settings: FilterSettings) -> None:
        self.settings = settings
        self._tracks: dict[int, RobotTrack] = {}
        self.lost_events = 0
        self.resets = 0

    def set_settings(self, settings: FilterSettings) -> None:
        """Use new tuning from now on, for existing tracks too (a new model restarts them)."""
        if settings.motion_model != self.settings.motion_model:
            self._tracks.clear()
        self.settings = settings
        for track in self._tracks.values():
            track.settings = settings

    @property
    def ids(self) -> list[int]:
        """Return the ids of the robots currently tracked, sorted."""
        return sorted(self._tracks)

    def track(self, robot_id: int) -> RobotTrack | None:
        """Return the track of a robot, or None when it is not tracked."""
        return self._tracks.get(robot_id)

    def update(self, measurements: Iterable[RobotMeasurement]) -> dict[int, str]:
        """Fuse measurements (at most one per robot per call, see fusion.fuse).

        Returns the robots whose measurement was not used, with why ('stale': older than the
        track, 'gated': an outlier); restarted tracks are counted in ``resets``.
        """
        refused: dict[int, str] = {}
        for measurement in measurements:
            track = self._tracks.get(measurement.robot_id)
            if track is None:
                self._tracks[measurement.robot_id] = RobotTrack(measurement, self.settings)
                continue
            outcome = track.update(measurement)
            if outcome == 'reset-needed':
                self._tracks[measurement.robot_id] = RobotTrack(measurement, self.settings)
                self.resets += 1
            elif outcome != 'updated':
                refused[measurement.robot_id] = outcome
        return refused

    def drop_lost(self, t: float) -> list[int]:
        """Drop robots unseen for longer than the timeout at time ``t``; return their ids."""
        lost = [i for i, track in self._tracks.items()
                if t - track.last_seen > self.settings.lost_timeout_s]
        for robot_id in lost:
            del self._tracks[robot_id]
        self.lost_events += len(lost)
        return sorted(lost)

    def estimates(self, t: float) -> list[RobotEstimate]:
        """Return the estimates at ``t`` of the robots tracked long enough, sorted by id."""
        return [self._tracks[i].estimate(t) for i in sorted(self._tracks)
                if self._tracks[i].updates >= self.settings.min_updates]
