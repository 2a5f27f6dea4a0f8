"""Fleets of profiled robots: bodies, contacts, push-out, motion within the profiles' limits."""

import math

import numpy as np
import pytest

from swarm_msgs_py.kinematics import BicycleLimits, Pose, UnicycleLimits

from testbed_drivers.bodies import Circle, wall_clearance
from testbed_drivers.errors import FleetError
from testbed_drivers.fake_microcar import FakeFirmware
from testbed_drivers.fake_player import FakePlayerServer
from testbed_drivers.fleet import Fleet, FleetConfig
from testbed_drivers.profiles import customised, profile, PROFILES

DT = 0.05
ARENA = {'arena_min': (0.0, 0.0), 'arena_max': (3.0, 3.0)}


def drive(fleet, t, seconds, velocities, each_step=None):
    """Command every robot (id order) for ``seconds``; call ``each_step(fleet)`` after steps.

    ``velocities``: one (vx, vy) per robot, or a function of the fleet that returns them.
    """
    ids = list(fleet.robots)
    for _ in range(round(seconds / DT)):
        t += DT
        wanted = velocities(fleet) if callable(velocities) else velocities
        fleet.command(ids, np.array(wanted, dtype=float), t)
        fleet.step(t, DT)
        if each_step is not None:
            each_step(fleet)
    return t


def towards_each_other(speed):
    """Return commands that send robots 1 and 2 towards each other (speed < 0: apart)."""
    def velocities(fleet):
        a, b = fleet.robots[1].pose, fleet.robots[2].pose
        d = math.hypot(b.x - a.x, b.y - a.y)
        ux, uy = (b.x - a.x) / d, (b.y - a.y) / d
        return [[speed * ux, speed * uy], [-speed * ux, -speed * uy]]
    return velocities


def centre_distance(fleet, a, b):
    pa, pb = fleet.robots[a].pose, fleet.robots[b].pose
    return math.hypot(pb.x - pa.x, pb.y - pa.y)


def test_the_default_profile_is_the_ideal_robot_of_before():
    ideal = FleetConfig().profile
    assert ideal is PROFILES['ideal'] and ideal.kinematics == 'unicycle'
    assert ideal.limits == UnicycleLimits()  # 0.3 m/s, 3 rad/s, 1 m/s^2 as ever
    assert ideal.footprint == Circle(0.05)   # the old robot_radius_m default
    assert BicycleLimits() == customised(ideal, 'bicycle').limits  # the old bicycle defaults


def test_profiles_customised_and_unknown():
    car = customised(PROFILES['microcar'], overrides={'wheelbase_m': 0.08, 'max_speed_mps': 0.0,
                                                      'max_turn_rate_rps': 9.0})
    assert car.limits.wheelbase_m == 0.08 and car.limits.max_speed_mps == 0.3  # 0 = keep
    assert car.footprint == PROFILES['microcar'].footprint
    assert customised(PROFILES['khepera3'], radius_m=0.08).footprint == Circle(0.08)
    assert customised(PROFILES['khepera3']) is PROFILES['khepera3']
    with pytest.raises(FleetError, match="unknown robot profile 'roomba'; known: ideal"):
        profile('roomba')
    with pytest.raises(FleetError, match='kinematics must be one of'):
        customised(PROFILES['ideal'], 'hovercraft')
    with pytest.raises(FleetError, match='max_steering_rad must be below pi/2'):
        customised(PROFILES['microcar'], overrides={'max_steering_rad': 1.6})


def test_the_fakes_default_to_the_profiles():
    assert FakeFirmware.create({1: Pose(0.0, 0.0, 0.0)}).limits == PROFILES['microcar'].limits
    server = FakePlayerServer(Pose(0.0, 0.0, 0.0))
    try:
        assert server.limits == PROFILES['khepera3'].limits
    finally:
        server.stop()


def test_two_robots_driven_into_each_other_count_one_contact_then_two():
    fleet = Fleet(FleetConfig(**ARENA), {1: Pose(1.0, 1.0, 0.0), 2: Pose(1.4, 1.0, math.pi)})
    distances = []
    t = drive(fleet, 0.0, 3.0, towards_each_other(0.2),
              lambda f: distances.append(centre_distance(f, 1, 2)))
    assert fleet.contacts.pair_contacts == 1 and fleet.contacts.touching_pairs == {(1, 2)}
    assert min(distances) == pytest.approx(0.1, abs=1e-9)  # pushed against, never through
    assert fleet.contacts.min_clearance_m == pytest.approx(0.0, abs=1e-9)
    assert fleet.measure(DT).vx == pytest.approx([0.0, 0.0], abs=1e-9)  # stalled
    t = drive(fleet, t, 3.0, towards_each_other(-0.2))  # turn round, drive apart
    assert fleet.contacts.touching_pairs == set() and centre_distance(fleet, 1, 2) > 0.3
    drive(fleet, t, 5.0, towards_each_other(0.2))
    assert fleet.contacts.pair_contacts == 2 and fleet.contacts.touching_pairs == {(1, 2)}


def test_without_separation_bodies_pass_through_and_the_overlap_is_measured():
    fleet = Fleet(FleetConfig(separate_bodies=False, **ARENA),
                  {1: Pose(1.0, 1.0, 0.0), 2: Pose(1.4, 1.03, math.pi)})
    drive(fleet, 0.0, 3.0, [[0.2, 0.0], [-0.2, 0.0]])
    assert fleet.robots[1].pose.x > fleet.robots[2].pose.x  # they went through
    assert fleet.contacts.pair_contacts == 1
    # Closest approach: 30 mm apart sideways, give or take a step's 20 mm along x.
    assert -0.07 <= fleet.contacts.min_clearance_m <= math.hypot(0.03, 0.02) - 0.1


def test_a_car_driven_into_a_wall_stays_inside_and_counts_one_wall_contact():
    config = FleetConfig(profile=PROFILES['microcar'], **ARENA)
    fleet = Fleet(config, {1: Pose(2.7, 1.5, 0.3)})
    gaps = []
    drive(fleet, 0.0, 4.0, [[0.3, 0.05]],
          lambda f: gaps.append(wall_clearance(f.bodies()[1], *ARENA.values())))
    assert min(gaps) == pytest.approx(0.0, abs=1e-12)
    assert fleet.contacts.wall_contacts == 1
    body = fleet.bodies()[1]
    assert max(x for x, _ in body.corners()) == pytest.approx(3.0)


def test_microcar_turns_no_tighter_than_its_steering_and_servo_allow():
    car = PROFILES['microcar'].limits
    fleet = Fleet(FleetConfig(profile=PROFILES['microcar'], **ARENA), {1: Pose(1.5, 1.5, 0.0)})
    robot = fleet.robots[1]
    history = [(robot.pose.x, robot.pose.y, robot.pose.theta, robot.steering, robot.speed)]
    drive(fleet, 0.0, 2.0, [[0.0, 0.2]], lambda f: history.append(
        (robot.pose.x, robot.pose.y, robot.pose.theta, robot.steering, robot.speed)))
    smallest_radius = car.wheelbase_m / math.tan(car.max_steering_rad)  # 0.137 m
    assert smallest_radius == pytest.approx(0.1373, abs=1e-4)
    for (x0, y0, t0, s0, v0), (x1, y1, t1, s1, v1) in zip(history, history[1:]):
        assert abs(s1 - s0) <= car.max_steering_rate_rps * DT + 1e-12  # servo slew
        assert abs(v1 - v0) <= car.max_accel_mps2 * DT + 1e-12
        turned = abs(math.remainder(t1 - t0, 2 * math.pi))
        path = math.hypot(x1 - x0, y1 - y0)
        # On a circle of radius R a chord c subtends 2 asin(c / 2R): no tighter circle.
        assert turned <= 2 * math.asin(min(1.0, path / (2 * smallest_radius))) + 1e-9
    assert max(abs(h[3]) for h in history) == pytest.approx(car.max_steering_rad)
    assert robot.pose.theta == pytest.approx(math.pi / 2, abs=0.05)  # it did come round
    # Unlike the ideal robot, which turns on the spot, the car moved while it turned.
    assert math.hypot(robot.pose.x - 1.5, robot.pose.y - 1.5) > smallest_radius


def test_khepera_turns_on_the_spot_within_its_wheel_limits_then_follows():
    k3 = PROFILES['khepera3'].limits
    fleet = Fleet(FleetConfig(profile=PROFILES['khepera3'], **ARENA), {1: Pose(1.5, 1.5, 0.0)})
    robot = fleet.robots[1]
    wheels = [robot.wheels]
    t = drive(fleet, 0.0, 0.3, [[-0.2, 0.0]], lambda f: wheels.append(robot.wheels))
    for (l0, r0), (l1, r1) in zip(wheels, wheels[1:]):
        assert abs(l1 - l0) <= k3.max_accel_mps2 * DT + 1e-12
        assert abs(r1 - r0) <= k3.max_accel_mps2 * DT + 1e-12
    assert robot.wheels == pytest.approx((-0.3, 0.3))  # command behind: a spin at the limit
    assert robot.steering == pytest.approx(2 * 0.3 / 0.0888)  # 6.8 rad/s
    assert (robot.pose.x, robot.pose.y) == pytest.approx((1.5, 1.5))
    drive(fleet, t, 2.0, [[-0.2, 0.0]])
    assert robot.pose.theta == pytest.approx(math.pi, abs=0.02) or \
        robot.pose.theta == pytest.approx(-math.pi, abs=0.02)
    assert fleet.measure(DT).vx[0] == pytest.approx(-0.2, abs=0.01)
