"""The fakes' bodies: footprints at the true poses, contacts counted as fleet_sim counts them."""

import math

import pytest

from swarm_msgs_py.kinematics import Pose

from testbed_drivers.body_watch import BodyWatch, parse_corner
from testbed_drivers.errors import FakeDeviceError
from testbed_drivers.fake_microcar import FakeFirmware, FakeMicrocarServer
from testbed_drivers.fake_player import FakePlayerServer
from testbed_drivers.profiles import profile


def test_micro_cars_touch_at_their_rectangles_ahead_of_the_rear_axle():
    watch = BodyWatch(profile('microcar').footprint)
    # Rear axles 0.12 m apart in a row: the body of the car behind reaches 88 mm ahead of
    # its axle, the one ahead 13 mm behind its own: 19 mm clear, no contact.
    events = watch.update({1: Pose(1.0, 1.0, 0.0), 2: Pose(1.12, 1.0, 0.0)})
    assert events.pairs == () and watch.tracker.pair_contacts == 0
    assert watch.tracker.min_clearance_m == pytest.approx(0.12 - 0.1016, abs=1e-9)
    # Car 1 drives on 3 cm: its nose enters car 2's tail (counted once while touching).
    events = watch.update({1: Pose(1.03, 1.0, 0.0), 2: Pose(1.12, 1.0, 0.0)})
    assert events.pairs == ((1, 2),)
    watch.update({1: Pose(1.031, 1.0, 0.0), 2: Pose(1.12, 1.0, 0.0)})
    assert watch.tracker.pair_contacts == 1
    # Back to back, the same axle distance leaves a wheelbase more room.
    apart = BodyWatch(profile('microcar').footprint)
    apart.update({1: Pose(1.0, 1.0, math.pi), 2: Pose(1.12, 1.0, 0.0)})
    assert apart.tracker.min_clearance_m == pytest.approx(0.12 + 0.075 - 0.1016, abs=1e-9)


def test_kheperas_touch_the_wall_and_each_other_as_circles():
    watch = BodyWatch(profile('khepera3').footprint, (0.0, 0.0), (2.0, 2.0))
    events = watch.update({7: Pose(0.06, 1.0, 0.0), 8: Pose(0.5, 1.0, 0.0)})
    assert events.walls == (7,) and watch.tracker.wall_contacts == 1
    watch.update({7: Pose(0.2, 1.0, 0.0), 8: Pose(0.32, 1.0, 0.0)})
    assert watch.tracker.summary()['pairs_in_contact'] == '7-8'


def test_the_fakes_report_their_true_poses():
    firmware = FakeFirmware.create({3: Pose(0.5, 0.6, 0.1)})
    server = FakeMicrocarServer(firmware)
    try:
        poses = server.poses()
        assert poses == {3: Pose(0.5, 0.6, 0.1)}
        poses[3].x = 9.0  # a copy: the car stays where it is
        assert firmware.cars[3].pose.x == 0.5
    finally:
        server.stop()
    player = FakePlayerServer(Pose(1.0, 1.1, 0.2), listen=('127.0.0.1', 0))
    try:
        assert player.true_pose() == Pose(1.0, 1.1, 0.2)
    finally:
        player.stop()


def test_bad_arenas_and_corners_are_refused():
    with pytest.raises(FakeDeviceError, match='must be below'):
        BodyWatch(profile('khepera3').footprint, (1.0, 0.0), (1.0, 2.0))
    assert parse_corner('1.5,2', '--arena-max') == (1.5, 2.0)
    with pytest.raises(FakeDeviceError, match="--arena-min: '1' is not x,y"):
        parse_corner('1', '--arena-min')
