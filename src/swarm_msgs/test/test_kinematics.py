"""Command conversions, limits and integration of the shared kinematics."""

import math

import pytest
from swarm_msgs_py.angles import wrap_angle
from swarm_msgs_py.kinematics import (BicycleLimits, body_to_differential, clamp_wheels,
                                      differential_to_body, DifferentialLimits,
                                      HeadingTracking, KinematicsError, PointTracking, Pose,
                                      step_bicycle, step_unicycle, to_bicycle, to_differential,
                                      to_unicycle, UnicycleLimits)

CAR = BicycleLimits(wheelbase_m=0.1, max_speed_mps=0.3, max_steering_rad=0.5)
KHEPERA = DifferentialLimits(axle_length_m=0.0888, max_wheel_speed_mps=0.3)
TRACK = HeadingTracking(heading_gain=3.0)


@pytest.mark.parametrize('angle, expected', [
    (0.0, 0.0), (math.pi, math.pi), (-math.pi, math.pi), (3 * math.pi, math.pi),
    (2 * math.pi + 0.1, 0.1), (-0.1, -0.1), (-2 * math.pi - 0.1, -0.1)])
def test_wrap_angle_lands_in_half_open_interval(angle, expected):
    assert wrap_angle(angle) == pytest.approx(expected)


def test_bicycle_straight_ahead_has_no_steering():
    assert to_bicycle(0.2, 0.0, 0.0, CAR, TRACK) == pytest.approx((0.2, 0.0))


@pytest.mark.parametrize('vy, sign', [(0.05, 1.0), (-0.05, -1.0)])
def test_bicycle_steers_towards_the_command_at_the_commanded_speed(vy, sign):
    speed, steering = to_bicycle(0.2, vy, 0.0, CAR, TRACK)
    error = math.atan2(vy, 0.2)
    assert speed == pytest.approx(math.hypot(0.2, vy))  # not shrunk by cos(error)
    assert steering == pytest.approx(math.atan(CAR.wheelbase_m * 3.0 * error / speed))
    assert math.copysign(1.0, steering) == sign


def test_a_car_keeps_its_speed_when_each_command_is_its_measured_velocity_turned():
    # The swarm controller steps its model from the measured velocity, so each command is
    # about the car's own velocity turned toward where the model wants it. A car that
    # slowed by cos(heading error) lost a little speed every step: the swarm's cars crawled.
    pose, speed = Pose(0.0, 0.0, 0.0), 0.2
    for step in range(400):  # 20 s at 20 Hz; the wanted direction turns at 0.6 rad/s
        wanted = 0.6 * 0.05 * step + 0.3
        speed, steering = to_bicycle(speed * math.cos(wanted), speed * math.sin(wanted),
                                     pose.theta, CAR, HeadingTracking(heading_gain=6.0))
        pose = step_bicycle(pose, speed, steering, CAR.wheelbase_m, 0.05)
    assert speed == pytest.approx(0.2)
    assert abs(wrap_angle(pose.theta - wanted)) < 0.3


def test_bicycle_clamps_speed_and_steering_at_limits():
    speed, steering = to_bicycle(5.0, 5.0, 0.0, CAR, TRACK)
    assert speed == CAR.max_speed_mps
    assert steering == CAR.max_steering_rad
    speed, steering = to_bicycle(0.01, -5.0, 0.0, CAR, TRACK)
    assert steering == -CAR.max_steering_rad


def test_bicycle_turns_round_at_full_lock_rather_than_reversing_unless_allowed():
    speed, steering = to_bicycle(-0.2, 0.01, 0.0, CAR, TRACK)
    assert speed == pytest.approx(math.hypot(-0.2, 0.01))  # a car turns only while moving
    assert steering == CAR.max_steering_rad
    speed, steering = to_bicycle(-0.2, -0.01, 0.0, CAR, TRACK)
    assert steering == -CAR.max_steering_rad
    speed, steering = to_bicycle(-0.2, 0.0, 0.0, CAR, HeadingTracking(allow_reverse=True))
    assert speed == pytest.approx(-0.2)
    assert steering == pytest.approx(0.0)


def test_a_car_commanded_backwards_turns_round_and_then_follows():
    pose = Pose(0.0, 0.0, 0.0)
    for _ in range(200):  # 10 s at 20 Hz
        speed, steering = to_bicycle(-0.2, 0.0, pose.theta, CAR, TRACK)
        pose = step_bicycle(pose, speed, steering, CAR.wheelbase_m, 0.05)
    assert abs(wrap_angle(pose.theta - math.pi)) < 0.05
    assert pose.x < -0.3  # heading back along -x once turned


def test_zero_command_stops_every_conversion():
    assert to_bicycle(0.0, 0.0, 1.0, CAR, TRACK) == (0.0, 0.0)
    assert to_differential(0.0, 0.0, 1.0, KHEPERA, TRACK) == (0.0, 0.0)
    assert to_unicycle(0.0, 0.0, 1.0, UnicycleLimits(), TRACK) == (0.0, 0.0)


def test_differential_turns_left_with_right_wheel_faster():
    left, right = to_differential(0.1, 0.05, 0.0, KHEPERA, TRACK)
    assert right > left
    forward, yaw_rate = differential_to_body(left, right, KHEPERA.axle_length_m)
    error = math.atan2(0.05, 0.1)
    assert forward == pytest.approx(math.hypot(0.1, 0.05) * math.cos(error))
    assert yaw_rate == pytest.approx(3.0 * error)


def test_differential_limit_scales_both_wheels_keeping_curvature():
    left, right = to_differential(3.0, 1.0, 0.0, KHEPERA, TRACK)
    assert max(abs(left), abs(right)) == pytest.approx(KHEPERA.max_wheel_speed_mps)
    raw_forward, raw_turn = TRACK.speed_and_turn(3.0, 1.0, 0.0)
    raw_left, raw_right = body_to_differential(raw_forward, raw_turn, KHEPERA.axle_length_m)
    assert max(abs(raw_left), abs(raw_right)) > KHEPERA.max_wheel_speed_mps
    assert left / right == pytest.approx(raw_left / raw_right)


def test_clamp_wheels_leaves_speeds_within_the_limit_alone():
    assert clamp_wheels(0.1, -0.2, 0.3) == (0.1, -0.2)
    assert clamp_wheels(0.6, -0.3, 0.3) == pytest.approx((0.3, -0.15))


def test_unicycle_integration_follows_a_circle_exactly():
    pose = Pose(0.0, 0.0, 0.0)
    for _ in range(100):
        pose = step_unicycle(pose, 0.1, 0.5, 2 * math.pi / 0.5 / 100)
    assert (pose.x, pose.y) == pytest.approx((0.0, 0.0), abs=1e-9)
    quarter = step_unicycle(Pose(0.0, 0.0, 0.0), 0.1, 0.5, math.pi / 2 / 0.5)
    assert (quarter.x, quarter.y, quarter.theta) == pytest.approx((0.2, 0.2, math.pi / 2))


def test_bicycle_turning_radius_is_wheelbase_over_tan_steering():
    steering = 0.4
    radius = CAR.wheelbase_m / math.tan(steering)
    half_turn_time = math.pi * radius / 0.2
    pose = step_bicycle(Pose(0.0, 0.0, 0.0), 0.2, steering, CAR.wheelbase_m, half_turn_time)
    assert (pose.x, pose.y) == pytest.approx((0.0, 2 * radius), abs=1e-9)


@pytest.mark.parametrize('kwargs, match', [
    ({'wheelbase_m': 0.0}, 'wheelbase_m'),
    ({'max_speed_mps': -1.0}, 'max_speed_mps'),
    ({'max_steering_rad': 1.6}, 'below pi/2'),
    ({'max_accel_mps2': math.nan}, 'max_accel_mps2')])
def test_bicycle_limits_reject_impossible_values(kwargs, match):
    with pytest.raises(KinematicsError, match=match):
        BicycleLimits(**kwargs)


def test_other_limits_reject_impossible_values():
    with pytest.raises(KinematicsError, match='axle_length_m'):
        DifferentialLimits(axle_length_m=0.0)
    with pytest.raises(KinematicsError, match='max_turn_rate_rps'):
        UnicycleLimits(max_turn_rate_rps=-1.0)
    with pytest.raises(KinematicsError, match='heading_gain'):
        HeadingTracking(heading_gain=0.0)


def test_unicycle_conversion_clamps_turn_rate():
    limits = UnicycleLimits(max_speed_mps=0.3, max_turn_rate_rps=1.0)
    forward, turn = to_unicycle(0.0, 1.0, 0.0, limits, TRACK)
    assert forward == pytest.approx(0.0, abs=1e-12)
    assert turn == 1.0


def _point_ahead(pose, projection):
    return (pose.x + projection * math.cos(pose.theta), pose.y + projection * math.sin(pose.theta))


@pytest.mark.parametrize(('vx', 'vy', 'theta'), [
    (0.2, 0.0, 0.0), (0.0, 0.2, 0.0), (-0.1, 0.15, 0.7), (0.05, -0.2, -2.5)])
def test_point_tracking_moves_the_point_ahead_at_the_command(vx, vy, theta):
    # The near-identity map: the point l ahead of the centre moves at exactly (vx, vy) at
    # the instant of the command, whatever the heading (reverse allowed).
    tracking = PointTracking(projection_m=0.05)
    forward, turn = tracking.speed_and_turn(vx, vy, theta)
    point_velocity = (forward * math.cos(theta) - 0.05 * turn * math.sin(theta),
                      forward * math.sin(theta) + 0.05 * turn * math.cos(theta))
    assert point_velocity == pytest.approx((vx, vy), abs=1e-12)


def test_point_tracking_point_follows_a_command_over_time_without_lag():
    # Integrated over small steps with a constant command, the point keeps the command's
    # velocity exactly (to the integration step) while the centre swings in behind it.
    tracking = PointTracking(projection_m=0.05)
    pose = Pose(0.0, 0.0, math.pi / 2)  # facing +y, commanded along +x
    dt = 0.001
    start = _point_ahead(pose, 0.05)
    for _ in range(1000):
        forward, turn = tracking.speed_and_turn(0.2, 0.0, pose.theta)
        pose = step_unicycle(pose, forward, turn, dt)
    end = _point_ahead(pose, 0.05)
    assert end[0] - start[0] == pytest.approx(0.2, abs=1e-3)
    assert end[1] - start[1] == pytest.approx(0.0, abs=1e-3)
    # The heading turns in at the rate |v| / l = 4 /s: pi/2 e^-4 after 1 s.
    assert pose.theta == pytest.approx(0.5 * math.pi * math.exp(-4.0), abs=1e-2)


def test_point_tracking_without_reverse_turns_towards_a_command_behind():
    tracking = PointTracking(projection_m=0.05, allow_reverse=False)
    assert tracking.speed_and_turn(-0.2, 0.0, 0.0) == (0.0, pytest.approx(4.0))
    forward, turn = tracking.speed_and_turn(-0.2, -0.1, 0.0)
    assert forward == 0.0 and turn < 0.0
    assert PointTracking(allow_reverse=True).speed_and_turn(-0.2, 0.0, 0.0)[0] == -0.2


def test_point_tracking_car_speed_is_the_component_along_the_heading():
    limits = BicycleLimits(wheelbase_m=0.075)
    speed, steering = to_bicycle(0.1, 0.02, 0.0, limits, PointTracking(projection_m=0.1))
    assert speed == pytest.approx(0.1)
    assert steering == pytest.approx(math.atan(0.075 * (0.02 / 0.1) / 0.1))
    # HeadingTracking keeps |v| (the car keeps its speed while it turns).
    speed, _ = to_bicycle(0.1, 0.1, 0.0, limits, HeadingTracking())
    assert speed == pytest.approx(math.hypot(0.1, 0.1))


def test_point_tracking_rejects_a_bad_projection():
    with pytest.raises(KinematicsError, match='projection_m must be > 0'):
        PointTracking(projection_m=0.0)
