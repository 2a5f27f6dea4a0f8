"""Body geometry and contact episodes: hand-derived clearances, walls, push-out, counting."""

import math

import pytest
from swarm_msgs_py.fault_log import FaultLog

from testbed_drivers.bodies import (Body, Circle, clearance, inside_walls, push_apart, Rectangle,
                                    separation, wall_clearance)
from testbed_drivers.contacts import ContactEvents, ContactTracker, RELEASE_M, report_contacts
from testbed_drivers.errors import FleetError

ROUND = Circle(0.05)
CAR = Rectangle(0.1, 0.05)  # 100 x 50 mm, centred on its pose
SQUARE = Rectangle(0.1, 0.1)
ARENA = ((0.0, 0.0), (1.0, 1.0))
S2 = math.sqrt(0.5)


def at(footprint, x, y, theta=0.0):
    return Body.at_pose(footprint, x, y, theta)


@pytest.mark.parametrize('x, expected', [(0.1, 0.0), (0.12, 0.02), (0.08, -0.02)])
def test_circle_circle_touching_apart_overlapping(x, expected):
    assert clearance(at(ROUND, 0.0, 0.0), at(ROUND, x, 0.0)) == pytest.approx(expected, abs=1e-12)


def test_circle_circle_normal_points_from_a_to_b():
    gap, nx, ny = separation(at(ROUND, 0.0, 0.0), at(ROUND, 0.0, -0.06))
    assert gap == pytest.approx(-0.04) and (nx, ny) == pytest.approx((0.0, -1.0))


@pytest.mark.parametrize('x, y, expected', [
    (0.1, 0.0, 0.0),      # end to end, touching
    (0.13, 0.0, 0.03),    # 30 mm apart along x
    (0.0, 0.05, 0.0),     # side by side, touching
    (0.0, 0.07, 0.02),
    (0.09, 0.01, -0.01),  # overlapping 10 mm in x (40 mm in y): penetration 10 mm
])
def test_axis_aligned_rectangles(x, y, expected):
    assert clearance(at(CAR, 0.0, 0.0), at(CAR, x, y)) == pytest.approx(expected, abs=1e-12)


def test_separated_corner_to_corner_distance_is_exact_not_the_axis_gap():
    # Squares of 100 mm, gaps 30 mm in x and 40 mm in y: the corners are 50 mm apart (the
    # separating axis alone would say 40 mm).
    assert clearance(at(SQUARE, 0.0, 0.0), at(SQUARE, 0.13, 0.14)) == pytest.approx(0.05)


@pytest.mark.parametrize('gap', [0.02, 0.0, -0.01])
def test_rotated_square_corner_against_a_rectangle_side(gap):
    # A square turned 45 degrees points a corner (half diagonal 0.1 / sqrt 2) at the
    # rectangle's right side (x = 0.05).
    x = 0.05 + gap + 0.1 * S2
    square = at(SQUARE, x, 0.0, math.pi / 4)
    assert clearance(at(CAR, 0.0, 0.0), square) == pytest.approx(gap, abs=1e-12)
    assert clearance(square, at(CAR, 0.0, 0.0)) == pytest.approx(gap, abs=1e-12)


def test_rotated_rectangles_end_to_end():
    theta = math.radians(30.0)
    c, s = math.cos(theta), math.sin(theta)
    a = at(CAR, 0.3, 0.4, theta)
    b = at(CAR, 0.3 + 0.11 * c, 0.4 + 0.11 * s, theta)  # 10 mm beyond a's front end
    assert clearance(a, b) == pytest.approx(0.01, abs=1e-12)
    crossed = at(CAR, 0.3, 0.4, theta + math.pi / 2)  # a cross: overlapping by half a width
    # Along a's width axis: 25 + 50 - 0 mm; along its length: 50 + 25 mm: 75 mm deep.
    assert clearance(a, crossed) == pytest.approx(-0.075, abs=1e-12)


@pytest.mark.parametrize('x, y, expected', [
    (0.08, 0.0, 0.01),                                # facing the short side
    (0.06, 0.045, math.hypot(0.01, 0.02) - 0.02),     # beyond the corner (0.05, 0.025)
    (0.04, 0.0, -0.03),                               # centre inside, 10 mm from the side
])
def test_circle_rectangle(x, y, expected):
    circle = at(Circle(0.02), x, y)
    assert clearance(at(CAR, 0.0, 0.0), circle) == pytest.approx(expected, abs=1e-12)
    assert clearance(circle, at(CAR, 0.0, 0.0)) == pytest.approx(expected, abs=1e-12)


def test_circle_rectangle_normal_points_out_of_the_rectangle():
    gap, nx, ny = separation(at(Circle(0.02), 0.04, 0.0), at(CAR, 0.0, 0.0))
    assert gap == pytest.approx(-0.03) and (nx, ny) == pytest.approx((-1.0, 0.0))


def test_a_car_body_sits_half_a_wheelbase_ahead_of_its_rear_axle():
    car = Rectangle(0.1016, 0.0508, center_offset_m=0.0375)
    body = Body.at_pose(car, 1.0, 1.0, math.pi / 2)
    assert (body.x, body.y) == pytest.approx((1.0, 1.0375))
    assert car.reach_m == pytest.approx(math.hypot(0.0508 + 0.0375, 0.0254))


def test_wall_clearance_and_the_shortest_move_inside():
    tilted = at(CAR, 0.1, 0.5, math.pi / 4)  # half extents (0.05 + 0.025) / sqrt 2 each way
    assert wall_clearance(tilted, *ARENA) == pytest.approx(0.1 - 0.075 * S2)
    out = at(ROUND, 0.98, 0.5)
    assert wall_clearance(out, *ARENA) == pytest.approx(-0.03)
    moved = inside_walls(out, *ARENA)
    assert (moved.x, moved.y) == pytest.approx((0.95, 0.5))
    assert inside_walls(tilted, *ARENA) is tilted


def test_push_apart_leaves_bodies_touching_and_inside():
    bodies = {1: at(ROUND, 0.5, 0.5), 2: at(ROUND, 0.56, 0.5), 3: at(CAR, 0.2, 0.2),
              4: at(CAR, 0.29, 0.21)}
    placed = push_apart(bodies, *ARENA)
    assert clearance(placed[1], placed[2]) == pytest.approx(0.0, abs=1e-12)
    assert (placed[1].x, placed[2].x) == pytest.approx((0.48, 0.58))  # half the 40 mm each
    assert clearance(placed[3], placed[4]) == pytest.approx(0.0, abs=1e-12)
    against_wall = push_apart({1: at(ROUND, 0.05, 0.5), 2: at(ROUND, 0.1, 0.5)}, *ARENA)
    assert against_wall[1].x == pytest.approx(0.05)  # the wall holds it
    assert clearance(against_wall[1], against_wall[2]) == pytest.approx(0.0, abs=1e-9)


def test_contact_episodes_count_once_each_with_hysteresis():
    tracker = ContactTracker()

    def look(gap):
        return tracker.update({1: at(ROUND, 0.5, 0.5), 2: at(ROUND, 0.6 + gap, 0.5)}, *ARENA)

    assert look(0.2).pairs == () and tracker.pair_contacts == 0
    assert look(0.0).pairs == ((1, 2),)
    for gap in (-0.01, 0.0, 0.5 * RELEASE_M):  # still the same contact
        assert look(gap).pairs == ()
    assert tracker.pair_contacts == 1 and tracker.touching_pairs == {(1, 2)}
    look(2 * RELEASE_M)  # apart: the episode ends
    assert tracker.touching_pairs == set()
    assert look(0.0).pairs == ((1, 2),)
    assert tracker.pair_contacts == 2 and tracker.contacts == 2
    assert tracker.min_clearance_m == pytest.approx(-0.01)


def test_min_clearance_is_the_smallest_seen_and_far_pairs_do_not_hide_it():
    tracker = ContactTracker()
    for gap in (0.3, 0.07, 0.2):
        tracker.update({1: at(ROUND, 0.1, 0.5), 2: at(ROUND, 0.2 + gap, 0.5),
                        3: at(ROUND, 0.9, 0.9)}, *ARENA)
    assert tracker.min_clearance_m == pytest.approx(0.07)
    summary = tracker.summary()
    assert summary['min_clearance_m'] == '0.0700' and summary['pair_contacts'] == '0'
    assert summary['pairs_in_contact'] == ''


def test_wall_contacts_count_episodes_and_the_summary_names_them():
    tracker = ContactTracker()
    for x in (0.5, 0.95, 0.95, 0.9, 0.95):
        tracker.update({7: at(ROUND, x, 0.5)}, *ARENA)
    assert tracker.wall_contacts == 2 and tracker.pair_contacts == 0
    assert tracker.min_clearance_m == math.inf
    assert tracker.summary()['robots_at_walls'] == '7'
    assert tracker.summary()['min_clearance_m'] == 'inf'
    assert tracker.min_wall_clearance_m == pytest.approx(0.0, abs=1e-12)


@pytest.mark.parametrize('make, match', [
    (lambda: Circle(0.0), 'radius_m > 0'),
    (lambda: Rectangle(0.1, -0.05), 'width_m > 0'),
    (lambda: Rectangle(0.1, 0.05, math.nan), 'center_offset_m must be finite')])
def test_impossible_footprints_are_rejected(make, match):
    with pytest.raises(FleetError, match=match):
        make()


def test_contacts_are_logged_per_pair_when_they_start_and_when_they_end():
    log = FaultLog(repeat_s=10.0, quiet_s=1.0)
    tracker = ContactTracker(pair_contacts=1, min_clearance_m=-0.002, touching_pairs={(1, 2)})
    pair = ContactEvents(pairs=((1, 2),))
    [start] = report_contacts(log, pair, tracker, 0.0)
    assert start.describe() == ('contact: robots 1 and 2 touch (1 pair, 0 wall contacts so '
                                'far; smallest clearance -0.0020 m)')
    assert report_contacts(log, ContactEvents(), tracker, 4.0) == []  # still touching
    tracker.touching_walls.add(3)
    [wall] = report_contacts(log, ContactEvents(walls=(3,)), tracker, 5.0)
    assert wall.detail.startswith('robot 3 touches an arena wall')  # another key
    tracker.touching_pairs.clear()
    assert report_contacts(log, pair, tracker, 5.5) == []  # a second episode, within 10 s
    tracker.touching_walls.clear()
    ended = report_contacts(log, ContactEvents(), tracker, 6.6)
    assert [e.describe() for e in ended] == [
        'contact: robot 3 touches an arena wall ended after 1 time in 0.5 s',  # held at 5.5
        'contact: robots 1 and 2 touch ended after 2 times in 5.5 s']
