"""The safety filter's core: pairs kept apart, walls kept, speed clamped, safe input untouched."""

from __future__ import annotations

import math

import numpy as np
import pytest
from swarm_control.errors import ControlError, SafetyError
from swarm_control.safety import (body_radius, filter_velocities, ROBOT_RADII_M,
                                  SafetySettings)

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
