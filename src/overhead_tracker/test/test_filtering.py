"""Per-robot Kalman filters: velocity, heading wrap, lost robots, resets."""

from __future__ import annotations

import math

import numpy as np
from overhead_tracker.errors import TrackerError
from overhead_tracker.filtering import FilterSettings, MOTION_MODELS, RobotTrack, TrackSet
from overhead_tracker.measurement import RobotMeasurement
import pytest
from swarm_msgs_py.angles import wrap_angle


def measurement(robot_id, t, x, y, theta=0.0, sigma=3e-4, theta_sigma=0.01):
    return RobotMeasurement(robot_id=robot_id, t=t, position=np.array([x, y]),
                            position_cov=np.eye(2) * sigma ** 2, theta=wrap_angle(theta),
                            theta_var=theta_sigma ** 2, cameras=('top',))


def run_constant_velocity(velocity, sigma, settings, rate=60.0, frames=240):
    rng = np.random.default_rng(1)
    tracks = TrackSet(settings)
    filtered, raw = [], []
    previous = None
    for k in range(frames):
        t = k / rate
        truth = np.array([0.5, 0.5]) + np.array(velocity) * t
        noisy = truth + rng.normal(0.0, sigma, 2)
        tracks.update([measurement(1, t, *noisy, sigma=sigma)])
        estimate = tracks.track(1).estimate(t)
        if k >= 30:
            filtered.append(np.linalg.norm(estimate.velocity - velocity))
            raw.append(np.linalg.norm((noisy - previous) * rate - velocity))
        previous = noisy
    return float(np.median(filtered)), float(np.median(raw))


@pytest.mark.parametrize('velocity', [(0.0, 0.0), (0.2, -0.1), (-0.5, 0.3)])
def test_velocity_converges_to_the_true_velocity(velocity):
    # Position noise as the tracker measures it (about 0.05 mm per axis at 720p). The default
    # process noise follows turning robots (about 1 m/s^2), so at 60 Hz it smooths little:
    # the 10 mm/s median is the bound.
    filtered, raw = run_constant_velocity(velocity, 5e-5, FilterSettings())
    print(f'velocity {velocity}: filtered median {filtered * 1000:.1f} mm/s, raw differences '
          f'{raw * 1000:.1f} mm/s')
    assert filtered < 0.010


def test_lower_process_noise_smooths_noisy_positions_better_than_raw_differences():
    filtered, raw = run_constant_velocity((0.2, -0.1), 3e-4,
                                          FilterSettings(acceleration_psd=0.005))
    print(f'0.3 mm noise: filtered median {filtered * 1000:.1f} mm/s, raw {raw * 1000:.1f} mm/s')
    assert filtered < 0.4 * raw


def test_constant_acceleration_model_follows_a_turning_robot_with_less_lag():
    rng = np.random.default_rng(2)
    errors = {}
    for model in MOTION_MODELS:
        tracks = TrackSet(FilterSettings(motion_model=model))
        error = []
        for k in range(180):
            t = k / 60.0
            angle = 2.0 * t   # 0.2 m/s on a 0.1 m circle
            position = 0.1 * np.array([math.cos(angle), math.sin(angle)])
            velocity = 0.2 * np.array([-math.sin(angle), math.cos(angle)])
            tracks.update([measurement(1, t, *(position + rng.normal(0, 5e-5, 2)), sigma=5e-5)])
            if k >= 30:
                error.append(np.linalg.norm(tracks.estimates(t)[0].velocity - velocity))
        errors[model] = float(np.median(error))
    print({model: f'{value * 1000:.1f} mm/s' for model, value in errors.items()})
    assert errors['constant_acceleration'] < 0.7 * errors['constant_velocity']
    assert errors['constant_acceleration'] < 0.006


def test_unknown_motion_model_is_refused():
    with pytest.raises(TrackerError, match='motion_model "jerky" is not one of'):
        FilterSettings(motion_model='jerky')


def test_heading_filter_crosses_plus_minus_pi_without_a_jump():
    tracks = TrackSet(FilterSettings())
    rate = 1.0  # rad/s, starting just below pi
    for k in range(60):
        t = k / 60.0
        tracks.update([measurement(1, t, 0.5, 0.5, theta=math.pi - 0.3 + rate * t)])
        estimate = tracks.track(1).estimate(t)
        truth = wrap_angle(math.pi - 0.3 + rate * t)
        if k > 10:
            assert abs(wrap_angle(estimate.theta - truth)) < 0.01
            assert -math.pi < estimate.theta <= math.pi
    assert estimate.turn_rate == pytest.approx(rate, abs=0.05)


def test_robot_unseen_for_the_timeout_is_lost_then_starts_a_fresh_track():
    tracks = TrackSet(FilterSettings(lost_timeout_s=0.3))
    for k in range(10):
        tracks.update([measurement(1, k * 0.05, 0.1 * k * 0.05, 0.0),
                       measurement(2, k * 0.05, 1.0, 1.0)])
    # Robot 1 disappears at t = 0.45; robot 2 stays.
    for k in range(10, 30):
        t = k * 0.05
        tracks.update([measurement(2, t, 1.0, 1.0)])
        lost = tracks.drop_lost(t)
        ids = [e.robot_id for e in tracks.estimates(t)]
        if t - 0.45 <= 0.3 + 1e-9:
            assert ids == [1, 2] and lost == []
            age = tracks.estimates(t)[0].age_s
            assert age == pytest.approx(t - 0.45)
        else:
            assert ids == [2]
    assert tracks.lost_events == 1
    tracks.update([measurement(1, 1.6, 0.5, 0.5)])
    fresh = tracks.track(1)
    assert fresh is not None and fresh.updates == 1
    assert [e.robot_id for e in tracks.estimates(1.6)] == [2]   # until its second measurement


def test_a_jump_beyond_the_reset_distance_restarts_the_track():
    tracks = TrackSet(FilterSettings(reset_distance_m=0.1))
    for k in range(5):
        tracks.update([measurement(1, k * 0.02, 0.5, 0.5)])
    tracks.update([measurement(1, 0.1, 1.5, 0.5)])
    assert tracks.resets == 1
    np.testing.assert_allclose(tracks.track(1).estimate(0.1).position, [1.5, 0.5])
    assert tracks.estimates(0.1) == []     # a fresh track waits for its second measurement


def test_a_new_robot_is_reported_from_its_second_measurement():
    tracks = TrackSet(FilterSettings())
    tracks.update([measurement(3, 0.0, 0.5, 0.5)])
    assert tracks.estimates(0.0) == []
    tracks.update([measurement(3, 0.1, 0.51, 0.5)])
    estimate = tracks.estimates(0.1)[0]
    assert estimate.robot_id == 3 and estimate.velocity[0] > 0.0


def test_measurement_older_than_the_state_is_refused_and_reported():
    track = RobotTrack(measurement(1, 1.0, 0.5, 0.5), FilterSettings())
    assert track.update(measurement(1, 0.9, 0.6, 0.5)) == 'stale'
    assert track.update(measurement(1, 1.1, 0.5, 0.5)) == 'updated'
    tracks = TrackSet(FilterSettings())
    assert tracks.update([measurement(2, 1.0, 0.5, 0.5)]) == {}
    assert tracks.update([measurement(2, 0.5, 0.5, 0.5)]) == {2: 'stale'}


def test_gating_refuses_outliers_when_enabled():
    track = RobotTrack(measurement(1, 0.0, 0.5, 0.5), FilterSettings(gate_sigmas=5.0))
    for k in range(1, 20):
        track.update(measurement(1, k / 60, 0.5, 0.5))
    assert track.update(measurement(1, 20 / 60, 0.52, 0.5)) == 'gated'
    assert track.rejected == 1


def test_covariance_stays_symmetric_positive_definite():
    rng = np.random.default_rng(3)
    tracks = TrackSet(FilterSettings())
    for k in range(200):
        t = k / 30 + rng.uniform(0, 0.01)
        tracks.update([measurement(5, t, *(rng.normal(0.5, 1e-3, 2)))])
    covariance = tracks.estimates(t + 0.1)[0].covariance
    np.testing.assert_allclose(covariance, covariance.T, atol=1e-15)
    assert np.all(np.linalg.eigvalsh(covariance) > 0)


def test_new_settings_apply_to_existing_tracks():
    tracks = TrackSet(FilterSettings(lost_timeout_s=10.0))
    tracks.update([measurement(1, 0.0, 0.5, 0.5)])
    tracks.set_settings(FilterSettings(lost_timeout_s=0.1))
    assert tracks.drop_lost(0.2) == [1]
