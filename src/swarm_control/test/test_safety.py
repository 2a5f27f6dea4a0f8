"""The safety filter's core: pairs kept apart, walls kept, speed clamped, safe input untouched."""

from __future__ import annotations

import math

import numpy as np
import pytest
from swarm_control.errors import ControlError, SafetyError
from swarm_control.safety import body_radius, filter_velocities, ROBOT_RADII_M, SafetySettings
from swarm_control.safety_cars import (CarGeometry, CARS, certify_car_speeds,
                                       RIGHT_OF_WAY_MARGIN_M)

DT = 0.02
SETTINGS = SafetySettings(margin_m=0.02, gamma=5.0, max_speed_mps=0.3,
                          arena_min=(0.0, 0.0), arena_max=(3.0, 3.0))


def run(positions, radii, velocity_law, settings=SETTINGS, steps=250, dt=DT):
    """Integrate single integrators with the filter in the loop; return the trajectory."""
    x = np.array(positions, dtype=float)
    ids = np.arange(len(x))
    trajectory = [x.copy()]
    results = []
    for _ in range(steps):
        result = filter_velocities(ids, x, radii, velocity_law(x), settings)
        x = x + dt * result.velocities
        trajectory.append(x.copy())
        results.append(result)
    return np.array(trajectory), results


def pair_distances(trajectory):
    first, second = np.triu_indices(trajectory.shape[1], k=1)
    return np.linalg.norm(trajectory[:, first] - trajectory[:, second], axis=2)


def test_body_radii_of_the_robot_types():
    assert body_radius('microcar', 0.0) == pytest.approx(0.0568, abs=1e-4)
    assert body_radius('khepera3', 0.0) == 0.065
    assert body_radius('virtual', 0.04) == 0.04
    assert set(ROBOT_RADII_M) == {'microcar', 'khepera3'}
    with pytest.raises(SafetyError, match="robot type 'roomba' is unknown"):
        body_radius('roomba', 0.05)
    with pytest.raises(SafetyError, match='virtual_radius_m'):
        body_radius('virtual', 0.0)


def test_two_robots_heading_at_each_other_are_slowed_and_never_touch():
    radii = np.array([ROBOT_RADII_M['khepera3'], ROBOT_RADII_M['microcar']])
    trajectory, results = run([[1.0, 1.5], [2.0, 1.5]], radii,
                              lambda x: np.array([[0.3, 0.0], [-0.3, 0.0]]), steps=300)
    distance = pair_distances(trajectory)[:, 0]
    bound = radii.sum() + SETTINGS.margin_m
    assert distance.min() >= bound - 1e-9
    assert distance[-1] < bound + 0.01  # they did close in, up to the bound
    slowed = [item for result in results for item in result.interventions]
    assert slowed and all(item.kinds == {'pair'} for item in slowed)
    assert {item.partners for item in slowed if item.robot_id == 0} == {(1,)}
    assert all(item.speed_change_mps < 0.0 for item in slowed)
    print(f'closest approach {distance.min():.4f} m, bound {bound:.4f} m')


def test_a_deflected_pair_passes_beside_each_other():
    # Slightly offset head-on: the filter deflects them sideways rather than only stopping.
    radii = np.full(2, 0.05)
    trajectory, results = run([[1.0, 1.5], [2.0, 1.52]], radii,
                              lambda x: np.array([[0.3, 0.0], [-0.3, 0.0]]), steps=400)
    assert pair_distances(trajectory).min() >= 0.12 - 1e-9
    assert trajectory[-1, 0, 0] > trajectory[-1, 1, 0]  # they got past each other
    turned = max(item.turn_rad for result in results for item in result.interventions)
    assert turned > 0.1


def test_a_robot_driven_at_a_wall_stops_at_it():
    radius = 0.065
    trajectory, results = run([[2.5, 1.5]], [radius], lambda x: np.array([[0.3, 0.0]]),
                              steps=300)
    limit = 3.0 - radius - SETTINGS.margin_m
    assert trajectory[:, 0, 0].max() <= limit + 1e-12
    assert trajectory[-1, 0, 0] == pytest.approx(limit, abs=1e-3)
    walls = {item.walls for result in results for item in result.interventions}
    assert walls == {('x_max',)}
    assert results[-1].velocities[0, 0] == pytest.approx(0.0, abs=1e-3)


def test_a_robot_outside_the_arena_is_sent_back_in():
    result = filter_velocities([7], [[-0.2, 1.0]], [0.05], [[0.0, 0.1]], SETTINGS)
    assert result.velocities[0, 0] > 0.0
    assert result.interventions[0].walls == ('x_min',)


def test_speed_is_clamped_and_reported():
    result = filter_velocities([4, 5], [[1.0, 1.0], [2.0, 2.0]], [0.05, 0.05],
                               [[0.6, 0.8], [0.1, 0.0]], SETTINGS)
    assert np.hypot(*result.velocities[0]) == pytest.approx(0.3)
    assert result.velocities[0] == pytest.approx([0.18, 0.24])
    assert (result.velocities[1] == [0.1, 0.0]).all()
    (item,) = result.interventions
    assert (item.robot_id, item.kinds) == (4, {'speed'})
    assert item.speed_change_mps == pytest.approx(-0.7)
    assert result.count('speed') == 1 and result.count('pair') == 0


def test_safe_desired_velocities_pass_exactly_unchanged():
    rng = np.random.default_rng(3)
    positions = np.array([[0.5 + 0.5 * (k % 5), 0.5 + 0.5 * (k // 5)] for k in range(20)])
    desired = rng.uniform(-0.2, 0.2, (20, 2))
    result = filter_velocities(np.arange(20), positions, np.full(20, 0.0568), desired,
                               SETTINGS)
    assert (result.velocities == desired).all()
    assert result.interventions == () and result.feasible


def test_a_pair_constraint_inactive_at_full_speed_is_not_touched():
    # Close but separating: no change even though the pair's constraint is in the problem.
    result = filter_velocities([0, 1], [[1.0, 1.0], [1.14, 1.0]], [0.05, 0.05],
                               [[-0.3, 0.0], [0.3, 0.0]], SETTINGS)
    assert (result.velocities == [[-0.3, 0.0], [0.3, 0.0]]).all()


def test_many_robots_from_a_random_start_never_violate_a_constraint():
    rng = np.random.default_rng(11)
    count = 20
    radii = rng.choice([ROBOT_RADII_M['microcar'], ROBOT_RADII_M['khepera3'], 0.04], count)
    positions = []
    while len(positions) < count:  # a random start with every constraint met
        candidate = rng.uniform(0.2, 2.8, 2)
        if all(np.hypot(*(candidate - p)) > 0.25 for p in positions):
            positions.append(candidate)
    goals = rng.uniform(0.3, 2.7, (count, 2))

    def toward_goals(x):
        return 1.5 * (goals - x) + rng.normal(0.0, 0.2, x.shape)

    trajectory, results = run(positions, radii, toward_goals, steps=500)
    first, second = np.triu_indices(count, k=1)
    bound = radii[first] + radii[second] + SETTINGS.margin_m
    assert (pair_distances(trajectory) >= bound - 1e-9).all()
    inset = (radii + SETTINGS.margin_m)[None, :]
    assert (trajectory[..., 0] >= inset - 1e-9).all()
    assert (trajectory[..., 0] <= 3.0 - inset + 1e-9).all()
    assert (trajectory[..., 1] >= inset - 1e-9).all()
    assert (trajectory[..., 1] <= 3.0 - inset + 1e-9).all()
    speeds = np.array([np.hypot(*r.velocities.T) for r in results])
    assert speeds.max() <= 0.3 * (1 + 1e-9)
    assert all(r.feasible for r in results)
    assert sum(r.count('pair') for r in results) > 0
    assert min(r.min_clearance_m for r in results) >= SETTINGS.margin_m - 1e-9


def test_the_cubic_barrier_also_keeps_pairs_apart():
    settings = SafetySettings(barrier='cubic', gamma=1e4, max_speed_mps=0.3)
    trajectory, _ = run([[1.0, 1.5], [1.6, 1.5]], np.full(2, 0.05),
                        lambda x: np.array([[0.3, 0.0], [-0.3, 0.0]]), settings=settings)
    assert pair_distances(trajectory).min() >= 0.12 - 1e-9


def test_a_robot_not_controlled_is_an_obstacle_at_its_velocity():
    result = filter_velocities([0, 1], [[1.0, 1.0], [1.13, 1.0]], [0.05, 0.05],
                               [[0.3, 0.0], [0.0, 0.0]], SETTINGS,
                               controlled=np.array([True, False]),
                               velocities=[[0.0, 0.0], [0.1, 0.0]])
    assert result.velocities[1] == pytest.approx([0.1, 0.0])
    assert result.velocities[0, 0] == pytest.approx(0.1 + 0.0125 / 0.26)  # gamma h / 2|d|
    assert [item.robot_id for item in result.interventions] == [0]


def test_coincident_robots_are_stopped_and_reported_infeasible():
    result = filter_velocities([0, 1, 2], [[1.0, 1.0], [1.0, 1.0], [2.0, 2.0]],
                               [0.05] * 3, [[0.1, 0.0], [0.0, 0.1], [0.1, 0.1]], SETTINGS)
    assert not result.feasible and result.stopped_ids == (0, 1)
    assert (result.velocities[:2] == 0.0).all() and (result.velocities[2] == 0.1).all()
    assert all('infeasible' in item.kinds for item in result.interventions)


def test_no_robots_is_no_commands():
    result = filter_velocities([], np.zeros((0, 2)), [], np.zeros((0, 2)), SETTINGS)
    assert result.velocities.shape == (0, 2) and math.isinf(result.min_clearance_m)


@pytest.mark.parametrize(('arguments', 'message'), [
    ({'ids': [0, 0]}, r'ids must be unique; repeated: \[0\]'),
    ({'positions': [[0.0, 0.0]]}, r'positions must have shape \(2, 2\)'),
    ({'radii': [0.05, -0.1]}, r'radii must be > 0; ids \[1\]'),
    ({'desired': [[0.0, math.nan], [0.0, 0.0]]}, r'desired is not finite for ids \[0\]'),
    ({'controlled': [1, 0]}, 'controlled must be a boolean array'),
    ({'ids': [0.5, 1.5]}, 'ids must be a 1-D array of integers'),
])
def test_bad_inputs_raise_a_control_error_naming_the_problem(arguments, message):
    inputs = {'ids': [0, 1], 'positions': [[1.0, 1.0], [2.0, 2.0]], 'radii': [0.05, 0.05],
              'desired': [[0.0, 0.0], [0.0, 0.0]]}
    inputs.update(arguments)
    controlled = inputs.pop('controlled', None)
    with pytest.raises(ControlError, match=message):
        filter_velocities(inputs['ids'], inputs['positions'], inputs['radii'],
                          inputs['desired'], SETTINGS, controlled=controlled)


@pytest.mark.parametrize(('settings', 'message'), [
    ({'margin_m': -0.01}, 'margin_m must be finite and >= 0'),
    ({'gamma': 0.0}, 'gamma must be finite and > 0'),
    ({'barrier': 'quadratic'}, "barrier 'quadratic' is unknown"),
    ({'max_speed_mps': math.inf}, 'max_speed_mps must be finite'),
    ({'arena_min': (1.0, 0.0), 'arena_max': (1.0, 3.0)}, 'must be below arena_max'),
])
def test_bad_settings_raise_a_safety_error(settings, message):
    with pytest.raises(SafetyError, match=message):
        SafetySettings(**settings)


# Cars and unicycles: the motion the robot makes, not the velocity it is sent -------------

CAR_RADIUS = ROBOT_RADII_M['microcar']
MIN_TURN_RADIUS_M = 0.075 / math.tan(0.5)


def drive_cars(poses, commands_of, filtering, steps=200, dt=DT, reverse=False):
    """Rear-axle cars on the heading law (speed |v|, yaw rate towards v, turning radius bound)."""
    poses = np.array(poses, dtype=float)
    gaps = []
    for _ in range(steps):
        x, theta = poses[:, :2], poses[:, 2]
        sent = filtering(x, theta, commands_of(x))
        for k, (vx, vy) in enumerate(sent):
            speed = math.hypot(vx, vy)
            if speed == 0.0:
                continue
            error = math.remainder(math.atan2(vy, vx) - theta[k], 2 * math.pi)
            forward = speed
            if reverse and math.cos(error) < 0.0:
                forward = -speed
                error = math.remainder(error + math.pi, 2 * math.pi)
            turn = float(np.clip(3.0 * error, -speed / MIN_TURN_RADIUS_M,
                                 speed / MIN_TURN_RADIUS_M))
            poses[k, 0] += forward * math.cos(theta[k]) * dt
            poses[k, 1] += forward * math.sin(theta[k]) * dt
            poses[k, 2] += turn * dt
        first, second = np.triu_indices(len(poses), k=1)
        gaps.append((np.hypot(*(poses[first, :2] - poses[second, :2]).T)
                     - 2 * CAR_RADIUS).min())
    return poses, np.array(gaps)


def test_a_car_sent_sideways_drives_ahead_and_only_the_car_filter_stops_it():
    # Car 0 faces car 1, 0.22 m ahead, and is sent sideways (+y): a velocity that never
    # closes in, so the point filter passes it; the car drives ahead while it turns.
    poses = [[1.0, 1.5, 0.0], [1.22, 1.5, 0.0]]

    def commands(x):
        return np.array([[0.0, 0.3], [0.0, 0.0]])

    def points(x, theta, desired):
        return filter_velocities([0, 1], x, [CAR_RADIUS] * 2, desired, SETTINGS).velocities

    def cars(x, theta, desired):
        return certify_car_speeds([0, 1], x, theta, [CAR_RADIUS] * 2, desired,
                                  SETTINGS).velocities

    _, point_gaps = drive_cars(poses, commands, points)
    _, car_gaps = drive_cars(poses, commands, cars)
    assert point_gaps.min() < SETTINGS.margin_m / 2  # through the margin, certified or not
    assert car_gaps.min() >= SETTINGS.margin_m - 1e-3
    print(f'smallest gap: point filter {point_gaps.min():+.4f} m, car filter '
          f'{car_gaps.min():+.4f} m')


def test_car_speeds_only_brake_keep_the_direction_and_report_the_partner():
    # Car 0 heads at car 1 (0.17 m apart, inside the barrier's reach), sent up and right.
    result = certify_car_speeds([5, 6], [[1.0, 1.5], [1.17, 1.5]], [0.0, math.pi],
                                [CAR_RADIUS] * 2, [[0.2, 0.1], [0.0, 0.0]], SETTINGS)
    sent = result.velocities[0]
    assert 0.0 <= math.hypot(*sent) < math.hypot(0.2, 0.1)
    assert sent[0] * 0.1 == pytest.approx(sent[1] * 0.2)  # same direction
    (item,) = result.interventions
    assert (item.robot_id, item.kinds, item.partners) == (5, {'pair'}, (6,))
    # Moving away (or not towards the other) is never braked.
    away = certify_car_speeds([5, 6], [[1.0, 1.5], [1.25, 1.5]], [math.pi, 0.0],
                              [CAR_RADIUS] * 2, [[-0.2, 0.0], [0.2, 0.0]], SETTINGS)
    assert away.velocities.tolist() == [[-0.2, 0.0], [0.2, 0.0]] and not away.interventions


def test_a_car_moving_away_lets_the_other_come_on():
    # Car 1 drives away along its heading at 0.2 m/s: car 0 behind it may keep up (a bound
    # with a negative coefficient binds only if the other car's speed is cut).
    result = certify_car_speeds([0, 1], [[1.0, 1.5], [1.15, 1.5]], [0.0, 0.0],
                                [CAR_RADIUS] * 2, [[0.05, 0.0], [0.2, 0.0]], SETTINGS)
    assert result.velocities[1].tolist() == [0.2, 0.0]
    assert result.velocities[0, 0] > 0.0
    # Car 1 not commanded and standing still: car 0 is stopped (inside the bound).
    held = certify_car_speeds([0, 1], [[1.0, 1.5], [1.12, 1.5]], [0.0, 0.0],
                              [CAR_RADIUS] * 2, [[0.05, 0.0], [0.0, 0.0]], SETTINGS,
                              controlled=np.array([True, False]))
    assert held.velocities[0].tolist() == [0.0, 0.0]


def test_a_car_that_may_reverse_backs_away_from_a_car_ahead():
    # Inside the bound, facing car 1: forward is held, backing up (a command behind) is not.
    args = ([0, 1], [[1.0, 1.5], [1.12, 1.5]], [0.0, math.pi], [CAR_RADIUS] * 2)
    forward_only = certify_car_speeds(*args, [[-0.1, 0.0], [0.0, 0.0]], SETTINGS)
    backing = certify_car_speeds(*args, [[-0.1, 0.0], [0.0, 0.0]], SETTINGS, reverse=True)
    assert forward_only.velocities[0].tolist() == [0.0, 0.0]
    assert backing.velocities[0].tolist() == [-0.1, 0.0]


def test_cars_in_a_closed_loop_never_touch_and_keep_moving():
    # Six cars driven at each other's places (a swap), filtered with reverse allowed.
    rng = np.random.default_rng(3)
    start = np.array([[0.8 + 0.3 * (k % 3), 1.2 + 0.4 * (k // 3),
                       rng.uniform(-math.pi, math.pi)] for k in range(6)])
    goal = start[::-1, :2].copy()

    def commands(x):
        step = goal - x
        norm = np.maximum(np.hypot(*step.T), 1e-9)[:, None]
        return 0.2 * step / np.maximum(norm, 0.2)

    def cars(x, theta, desired):
        return certify_car_speeds(np.arange(6), x, theta, [CAR_RADIUS] * 6, desired,
                                  SETTINGS, reverse=True).velocities

    poses, gaps = drive_cars(start, commands, cars, steps=400, reverse=True)
    assert gaps.min() >= SETTINGS.margin_m - 2e-3
    assert np.hypot(*(poses[:, :2] - start[:, :2]).T).mean() > 0.1  # not frozen
    print(f'smallest gap {gaps.min():+.4f} m')


def test_unicycle_centres_are_certified_at_their_real_velocity():
    # Two Kheperas tracking points 5 cm ahead, commanded straight at each other and a bit
    # sideways: each centre moves at the command's part along its heading.
    radius, point = ROBOT_RADII_M['khepera3'], 0.05
    poses = np.array([[1.0, 1.5, 0.3], [1.6, 1.5, math.pi - 0.3]])
    closest = math.inf
    for _ in range(300):
        x, theta = poses[:, :2].copy(), poses[:, 2].copy()
        desired = np.array([[0.3, 0.05], [-0.3, -0.05]])
        sent = filter_velocities([0, 1], x, [radius] * 2, desired, SETTINGS,
                                 point_headings=theta).velocities
        for k in range(2):
            h = np.array([math.cos(theta[k]), math.sin(theta[k])])
            forward = float(sent[k] @ h)
            turn = float(h[0] * sent[k, 1] - h[1] * sent[k, 0]) / point
            poses[k, :2] += DT * forward * h
            poses[k, 2] += DT * turn
        closest = min(closest, math.hypot(*(poses[0, :2] - poses[1, :2])) - 2 * radius)
    assert SETTINGS.margin_m - 1e-3 <= closest < SETTINGS.margin_m + 0.02
    # The rows a heading cannot change are left out: sideways to both, nothing binds.
    side = filter_velocities([0, 1], [[1.0, 1.5], [1.2, 1.5]], [radius] * 2,
                             [[0.0, 0.0], [0.0, 0.0]], SETTINGS,
                             point_headings=[math.pi / 2, math.pi / 2])
    assert side.feasible
    print(f'closest centres {closest:+.4f} m')


def test_car_inputs_are_checked():
    with pytest.raises(SafetyError, match='headings must be 2 finite angles'):
        certify_car_speeds([0, 1], [[0.5, 0.5], [1.0, 1.0]], [0.0], [0.05] * 2,
                           [[0.0, 0.0]] * 2, SETTINGS)
    with pytest.raises(SafetyError, match='speed_limits'):
        certify_car_speeds([0, 1], [[0.5, 0.5], [1.0, 1.0]], [0.0, 0.0], [0.05] * 2,
                           [[0.0, 0.0]] * 2, SETTINGS, speed_limits=[-1.0, 0.0])


def test_the_others_yield_to_a_car_with_right_of_way_and_brake_it_only_if_they_cannot():
    # The leader (car 1) drives west at car 0, both facing west: car 0 drives away too.
    geometry = CARS['microcar']
    args = ([0, 1], [[1.0, 1.5], [1.15, 1.5]], [math.pi, math.pi], [CAR_RADIUS] * 2)
    options = {'reverse': True, 'geometry': geometry, 'right_of_way': [False, True]}
    moving = certify_car_speeds(*args, [[-0.2, 0.0], [-0.2, 0.0]], SETTINGS, **options)
    assert moving.velocities.tolist() == [[-0.2, 0.0], [-0.2, 0.0]]
    # Car 0 is sent nothing: braking cannot make way, so it drives out of the leader's way
    # along its axis (west, its heading), as fast as the leader comes.
    escaping = certify_car_speeds(*args, [[0.0, 0.0], [-0.2, 0.0]], SETTINGS, **options)
    assert escaping.velocities[1].tolist() == [-0.2, 0.0]
    assert escaping.velocities[0].tolist() == pytest.approx([-0.2, 0.0])
    assert not escaping.yield_failed and not moving.yield_failed
    # Car 2 stands right behind car 0 (its way out): car 0 goes first too, car 2 drives out
    # of its way in turn, and the leader keeps its speed.
    train = ([0, 1, 2], [[1.0, 1.5], [1.15, 1.5], [0.87, 1.5]], [math.pi] * 3,
             [CAR_RADIUS] * 3)
    chained = certify_car_speeds(*train, [[0.0, 0.0], [-0.2, 0.0], [0.0, 0.0]], SETTINGS,
                                 reverse=True, geometry=geometry,
                                 right_of_way=[False, True, False])
    np.testing.assert_allclose(chained.velocities, [[-0.2, 0.0]] * 3, atol=1e-9)
    assert not chained.yield_failed
    # With the west wall behind car 2, the three brake together: the leader is braked.
    walled = ([0, 1, 2], [[0.25, 1.5], [0.40, 1.5], [0.12, 1.5]], [math.pi] * 3,
              [CAR_RADIUS] * 3)
    held = certify_car_speeds(*walled, [[0.0, 0.0], [-0.2, 0.0], [0.0, 0.0]], SETTINGS,
                              reverse=True, geometry=geometry, right_of_way=[False, True, False])
    assert 0.0 <= -held.velocities[1, 0] < 0.1
    assert -held.velocities[0, 0] < 0.01 and -held.velocities[2, 0] < 0.01
    assert 'wall' in {kind for item in held.interventions for kind in item.kinds}
    # Without right of way the two share the braking (both are filtered at once).
    shared = certify_car_speeds(*args, [[-0.05, 0.0], [-0.2, 0.0]], SETTINGS,
                                reverse=True, geometry=geometry)
    assert -shared.velocities[1, 0] < 0.2


def test_a_leader_the_others_cannot_yield_to_is_braked_only_for_an_imminent_contact():
    # The leader (car 1) drives west at car 0, which cannot get out of the way (cars do not
    # reverse here). The leader keeps its speed until the others' margin is long passed,
    # and stops RIGHT_OF_WAY_MARGIN_M short of car 0, never touching it.
    settings = SafetySettings(margin_m=0.04, gamma=3.0, max_speed_mps=0.3,
                              arena_min=(0.0, 0.0), arena_max=(3.0, 3.0))
    x = np.array([[1.0, 1.5], [1.5, 1.5], [0.87, 1.5]])
    theta = [math.pi] * 3
    front, rear = CARS['microcar'].circles
    closest = math.inf
    speed_at_margin = None
    for _ in range(400):
        result = certify_car_speeds([0, 1, 2], x, theta, [CAR_RADIUS] * 3,
                                    [[0.0, 0.0], [-0.1, 0.0], [0.0, 0.0]], settings,
                                    geometry=CARS['microcar'],
                                    right_of_way=[False, True, False])
        assert result.velocities[[0, 2]].tolist() == [[0.0, 0.0]] * 2
        x = x + DT * result.velocities
        # The leader's front body circle to car 0's rear one (both face west).
        gap = (x[1, 0] - front[0]) - (x[0, 0] - rear[0]) - front[1] - rear[1]
        closest = min(closest, gap)
        if speed_at_margin is None and gap <= settings.margin_m:
            speed_at_margin = -result.velocities[1, 0]
    assert speed_at_margin is not None and speed_at_margin > 0.02
    assert RIGHT_OF_WAY_MARGIN_M - 1e-3 <= closest < RIGHT_OF_WAY_MARGIN_M + 2e-3


def test_a_car_is_held_by_its_two_half_circles_not_the_circle_round_it():
    # Car 1 (facing north) drives at car 0's side (car 0 faces east): it stops with its nose
    # about the margin plus the circles' 21 mm from car 0's side, where one circle round
    # each car would stop it 57 mm away.
    x = np.array([[1.0, 1.5], [1.0375, 1.2]])
    theta = [0.0, math.pi / 2]
    for _ in range(300):
        result = certify_car_speeds([0, 1], x, theta, [CAR_RADIUS] * 2,
                                    [[0.0, 0.0], [0.0, 0.1]], SETTINGS,
                                    geometry=CARS['microcar'])
        x = x + DT * result.velocities
    nose = x[1, 1] + 0.0375 + 0.0508
    side = x[0, 1] - 0.0254
    assert SETTINGS.margin_m < side - nose < 0.045
    single = CarGeometry(offset_m=CARS['microcar'].offset_m,
                         lateral_ratio=CARS['microcar'].lateral_ratio)
    held = certify_car_speeds([0, 1], x, theta, [CAR_RADIUS] * 2, [[0.0, 0.0], [0.0, 0.1]],
                              SETTINGS, geometry=single)
    assert held.velocities[1, 1] < 0.01
    with pytest.raises(SafetyError, match='offset_m > 0'):
        CarGeometry(circles=((0.0, 0.03),))


def test_a_car_a_wall_holds_still_backs_off_to_turn():
    # The car faces the east wall at its margin and is sent north-east: forward it may not
    # go, and standing it never turns; it backs off south-west, its nose swinging north.
    args = ([0], [[2.885, 1.5]], [0.0], [CAR_RADIUS], [[0.1, 0.1]], SETTINGS)
    backing = certify_car_speeds(*args, reverse=True, geometry=CARS['microcar'])
    np.testing.assert_allclose(backing.velocities, [[-0.1, -0.1]])
    held = certify_car_speeds(*args, geometry=CARS['microcar'])
    assert held.velocities.tolist() == [[0.0, 0.0]]
    assert certify_car_speeds(*args, reverse=True, geometry=CARS['microcar'],
                              back_off_walls=False).velocities.tolist() == [[0.0, 0.0]]


def test_a_car_with_right_of_way_is_still_kept_off_the_walls():
    # The leader drives at the west wall, its body 6 mm beyond the margin, far from car 0.
    x = [[1.5, 1.5], [0.12, 0.5]]
    result = certify_car_speeds([0, 1], x, [0.0, math.pi], [CAR_RADIUS] * 2,
                                [[0.1, 0.0], [-0.3, 0.0]], SETTINGS, reverse=True,
                                geometry=CARS['microcar'], right_of_way=[False, True])
    assert result.velocities[0].tolist() == [0.1, 0.0]
    assert 0.0 <= -result.velocities[1, 0] < 0.3
    assert [(item.robot_id, 'wall' in item.kinds) for item in result.interventions] == [(1, True)]
    assert not result.yield_failed
