"""The fleet simulator core: placement, commands, latency, watchdog, walls, noise, bodies."""

import math

import numpy as np
import pytest

from swarm_msgs_py.kinematics import BicycleLimits, PointTracking, Pose

from testbed_drivers.errors import FleetError
from testbed_drivers.fleet import Fleet, FleetConfig, random_poses
from testbed_drivers.profiles import customised, PROFILES

DT = 0.05


def run(fleet, start, seconds, commands=None):
    t = start
    for _ in range(round(seconds / DT)):
        t += DT
        if commands is not None:
            fleet.command(*commands, t)
        fleet.step(t, DT)
    return t


def test_random_poses_keep_their_distance_and_area():
    poses = random_poses(list(range(20)), (0.0, 0.0), (2.0, 2.0), 0.2,
                         np.random.default_rng(3))
    points = np.array([(p.x, p.y) for p in poses.values()])
    distances = np.linalg.norm(points[:, None] - points[None], axis=2)
    assert (distances[~np.eye(20, dtype=bool)] >= 0.2).all()
    assert ((points >= 0.0) & (points <= 2.0)).all()
    again = random_poses(list(range(20)), (0.0, 0.0), (2.0, 2.0), 0.2,
                         np.random.default_rng(3))
    assert again == poses


def test_random_poses_that_cannot_fit_raise():
    with pytest.raises(FleetError, match='cannot place 50 robots'):
        random_poses(list(range(50)), (0.0, 0.0), (0.5, 0.5), 0.3, np.random.default_rng(0),
                     max_attempts=2000)


def test_unicycle_robot_drives_to_the_commanded_velocity():
    fleet = Fleet(FleetConfig(), {1: Pose(1.0, 1.0, 0.0)})
    t = run(fleet, 0.0, 1.0, ([1], np.array([[0.2, 0.0]])))
    m = fleet.measure(DT)
    assert m.vx[0] == pytest.approx(0.2, abs=1e-6)
    assert m.x[0] == pytest.approx(1.0 + 0.2 * 1.0 - 0.2 ** 2 / 2.0, abs=0.02)  # accel 1 m/s^2
    assert t == pytest.approx(1.0)


def test_a_robot_tracking_its_control_point_moves_it_at_the_command():
    # Facing +y, commanded along +x: the point 5 cm ahead moves at the command from the
    # first step (to the step's arc), while the centre swings round behind it.
    fleet = Fleet(FleetConfig(tracking=PointTracking(projection_m=0.05)),
                  {1: Pose(1.0, 1.0, math.pi / 2)})
    point = []
    for k in range(40):
        fleet.command([1], np.array([[0.2, 0.0]]), k * DT)
        fleet.step(k * DT + DT, DT)
        pose = fleet.robots[1].pose
        point.append((pose.x + 0.05 * math.cos(pose.theta), pose.y + 0.05 * math.sin(pose.theta)))
    # Once up to speed (the fleet's acceleration limit), the point moves at 0.2 m/s along +x
    # and holds its y.
    late = np.array(point[20:])
    np.testing.assert_allclose(np.diff(late[:, 0]) / DT, 0.2, atol=0.01)
    np.testing.assert_allclose(late[:, 1], late[0, 1], atol=0.002)
    assert abs(fleet.robots[1].pose.theta) < 0.05


def test_speed_and_turn_limits_hold():
    config = FleetConfig(profile=customised(PROFILES['ideal'], overrides={
        'max_speed_mps': 0.1, 'max_turn_rate_rps': 0.5}))
    fleet = Fleet(config, {1: Pose(1.5, 1.0, 0.0)})
    run(fleet, 0.0, 0.5, ([1], np.array([[0.0, 5.0]])))
    robot = fleet.robots[1]
    assert abs(robot.steering) == pytest.approx(0.5)
    assert robot.speed <= 0.1 + 1e-12
    assert robot.pose.theta == pytest.approx(0.25, abs=1e-9)


def test_bicycle_cannot_turn_tighter_than_its_steering_allows():
    car = BicycleLimits(wheelbase_m=0.1, max_speed_mps=0.2, max_steering_rad=0.3)
    robot = customised(PROFILES['ideal'], 'bicycle', {
        'wheelbase_m': 0.1, 'max_speed_mps': 0.2, 'max_steering_rad': 0.3})
    assert robot.limits == BicycleLimits(wheelbase_m=0.1, max_speed_mps=0.2, max_steering_rad=0.3)
    fleet = Fleet(FleetConfig(profile=robot, arena_max=(10.0, 10.0)), {1: Pose(5.0, 5.0, 0.0)})
    run(fleet, 0.0, 1.0, ([1], np.array([[0.0, -0.2]])))  # still turning: at full lock
    robot = fleet.robots[1]
    assert robot.steering == pytest.approx(-0.3)
    yaw_rate = robot.speed * math.tan(robot.steering) / car.wheelbase_m
    assert abs(yaw_rate) <= 0.2 * math.tan(0.3) / 0.1 + 1e-9


def test_command_latency_delays_the_effect():
    fleet = Fleet(FleetConfig(command_latency_s=0.2), {1: Pose(1.0, 1.0, 0.0)})
    fleet.command([1], np.array([[0.2, 0.0]]), 0.0)
    t = run(fleet, 0.0, 0.15)
    assert fleet.robots[1].speed == 0.0
    run(fleet, t, 0.1)
    assert fleet.robots[1].speed > 0.0


def test_robot_without_fresh_command_brakes_to_a_stop():
    fleet = Fleet(FleetConfig(watchdog_timeout_s=0.3), {1: Pose(1.0, 1.0, 0.0)})
    t = run(fleet, 0.0, 0.5, ([1], np.array([[0.2, 0.0]])))
    assert fleet.robots[1].speed == pytest.approx(0.2)
    run(fleet, t, 0.6)  # 0.3 s watchdog + 0.2 s braking at 1 m/s^2
    assert fleet.robots[1].speed == 0.0


def test_walls_hold_robots_inside_the_arena():
    config = FleetConfig(arena_min=(0.0, 0.0), arena_max=(1.0, 1.0))  # ideal: 50 mm radius
    fleet = Fleet(config, {1: Pose(0.9, 0.5, 0.0)})
    run(fleet, 0.0, 2.0, ([1], np.array([[0.3, 0.0]])))
    assert fleet.robots[1].pose.x == pytest.approx(0.95)
    assert fleet.wall_contacts == 1  # one episode, however many steps it pushes
    assert fleet.measure(DT).vx[0] == pytest.approx(0.0)


def test_unknown_ids_are_returned():
    fleet = Fleet(FleetConfig(), {1: Pose(1.0, 1.0, 0.0)})
    assert fleet.command([1, 7], np.zeros((2, 2)), 0.0) == [7]


def test_noise_has_the_configured_spread_and_ground_truth_has_none():
    poses = {k: Pose(0.5 + 0.2 * k, 1.0, 0.0) for k in range(10)}
    config = FleetConfig(position_noise_m=0.01, velocity_noise_mps=0.02, heading_noise_rad=0.05)
    fleet = Fleet(config, poses, seed=5)
    errors, headings = [], []
    for _ in range(200):
        m = fleet.measure(DT)
        errors.append(m.x - np.array([p.x for p in poses.values()]))
        headings.append(m.theta)
    assert np.std(errors) == pytest.approx(0.01, rel=0.1)
    assert np.std(headings) == pytest.approx(0.05, rel=0.1)
    truth = fleet.measure(DT, noisy=False)
    assert truth.x.tolist() == [p.x for p in poses.values()]


@pytest.mark.parametrize('kwargs, match', [
    ({'position_noise_m': -0.01}, 'position_noise_m'),
    ({'command_latency_s': -0.1}, 'command_latency_s'),
    ({'watchdog_timeout_s': 0.0}, 'watchdog_timeout_s'),
    ({'arena_max': (0.05, 2.0)}, 'too small for a circle 100 mm across'),
    ({'profile': PROFILES['microcar'], 'arena_max': (0.1, 2.0)}, 'too small for a rectangle')])
def test_config_rejects_impossible_values(kwargs, match):
    with pytest.raises(FleetError, match=match):
        FleetConfig(**kwargs)
