"""The model's integrators and edges against independent restatements (issue 20 item 3).

Each test kills mutants of swarm_control/model.py that test_model.py let survive
(bench/bench_mutation.py): a moving leader at the integrator's stage times, the cutoff passed
through, the default integrator, the bounds of the arguments, numpy warnings under divergence.
"""

import math
import warnings

import numpy as np
import pytest
from swarm_control import model
from swarm_control.errors import ModelError
from swarm_control.model import accelerations, MorseParams, SwarmState

# Gains where every term is large in a step of 0.1 (the paper's are tiny per step).
STRONG = MorseParams(C0=0.3, Cl=0.2, Cr=2.0, Ca=1.0, lr=1.0, la=3.0, alpha=0.5, beta=0.4)
START = SwarmState(t=0.3, positions=np.array([[0.0, 0.0], [1.0, 0.2], [0.4, 1.5], [4.0, 3.0]]),
                   velocities=np.array([[0.0, 0.0], [0.2, -0.1], [-0.3, 0.1], [0.05, 0.4]]))
LEADER = 0


def circle(t):
    """Leader on the unit circle at unit speed: position and velocity at t."""
    return np.array([math.cos(t), math.sin(t)]), np.array([-math.sin(t), math.cos(t)])


def reference_step(state, dt, params, method, cutoff=None):
    """Step with the leader put on its path at each stage time, written from the docstring."""
    def derivative(t, x, v):
        x, v = x.copy(), v.copy()
        x[LEADER], v[LEADER] = circle(t)
        a = accelerations(x, v, circle(t)[0], params, cutoff)
        moving = v.copy()
        moving[LEADER] = a[LEADER] = 0.0
        return x, v, moving, a

    t = state.t
    if method == 'semi_implicit':
        x, v, _, a = derivative(t, state.positions, state.velocities)
        v = v + dt * a
        v_moving = v.copy()
        v_moving[LEADER] = 0.0
        x = x + dt * v_moving
    else:
        x, v, k1x, k1v = derivative(t, state.positions, state.velocities)
        _, _, k2x, k2v = derivative(t + dt / 2, x + dt / 2 * k1x, v + dt / 2 * k1v)
        _, _, k3x, k3v = derivative(t + dt / 2, x + dt / 2 * k2x, v + dt / 2 * k2v)
        _, _, k4x, k4v = derivative(t + dt, x + dt * k3x, v + dt * k3v)
        x = x + dt / 6 * (k1x + 2 * k2x + 2 * k3x + k4x)
        v = v + dt / 6 * (k1v + 2 * k2v + 2 * k3v + k4v)
    x[LEADER], v[LEADER] = circle(t + dt)
    return x, v


@pytest.mark.parametrize('cutoff', [None, 2.0])
@pytest.mark.parametrize('method', model.INTEGRATORS)
def test_a_step_follows_a_moving_leader_at_each_stage(method, cutoff):
    new = model.step(START, 0.1, STRONG, leader=circle, leader_index=LEADER, method=method,
                     cutoff=cutoff)
    positions, velocities = reference_step(START, 0.1, STRONG, method, cutoff)
    assert new.t == pytest.approx(0.4)
    np.testing.assert_allclose(new.positions, positions, rtol=0, atol=1e-12)
    np.testing.assert_allclose(new.velocities, velocities, rtol=0, atol=1e-12)


def test_the_cutoff_changes_a_step():
    # The last robot is beyond 2.0 of every other: a cutoff of 2.0 must change its motion.
    exact = model.step(START, 0.1, STRONG, leader=circle, leader_index=LEADER)
    cut = model.step(START, 0.1, STRONG, leader=circle, leader_index=LEADER, cutoff=2.0)
    assert np.abs(exact.velocities[3] - cut.velocities[3]).max() > 1e-4


def test_the_default_integrator_is_rk4():
    by_default = model.step(START, 0.1, STRONG, leader=circle, leader_index=LEADER)
    rk4 = model.step(START, 0.1, STRONG, leader=circle, leader_index=LEADER, method='rk4')
    np.testing.assert_array_equal(by_default.positions, rk4.positions)
    times, positions, _ = model.simulate(START, 0.1, 1, STRONG, leader=circle,
                                         leader_index=LEADER)
    np.testing.assert_array_equal(positions[1], rk4.positions)


def test_simulate_is_repeated_steps_from_the_leader_on_its_path():
    times, positions, velocities = model.simulate(START, 0.1, 3, STRONG, leader=circle,
                                                  leader_index=LEADER, method='rk4',
                                                  cutoff=2.0)
    assert times.shape == (4,) and positions.shape == velocities.shape == (4, 4, 2)
    np.testing.assert_allclose(times, [0.3, 0.4, 0.5, 0.6])
    first = START.positions.copy(), START.velocities.copy()
    first[0][LEADER], first[1][LEADER] = circle(0.3)
    np.testing.assert_array_equal(positions[0], first[0])
    np.testing.assert_array_equal(velocities[0], first[1])
    state = SwarmState(0.3, *first)
    for k in range(1, 4):
        state = model.step(state, 0.1, STRONG, leader=circle, leader_index=LEADER, cutoff=2.0)
        np.testing.assert_array_equal(positions[k], state.positions)
        np.testing.assert_array_equal(velocities[k], state.velocities)


def test_simulate_of_zero_steps_is_the_start():
    times, positions, velocities = model.simulate(START, 0.1, 0, STRONG)
    assert times.tolist() == [0.3]
    np.testing.assert_array_equal(positions, START.positions[None])
    np.testing.assert_array_equal(velocities, START.velocities[None])
    with pytest.raises(ModelError, match='steps must be >= 0, got -1'):
        model.simulate(START, 0.1, -1, STRONG)


def test_a_step_and_a_divergence_raise_no_numpy_warning():
    # The leader's row is masked and overwritten: no 0/0 may leak out as a warning; and a
    # divergence is a ModelError, not numpy's overflow (1e150 squared) nor its inf - inf.
    with warnings.catch_warnings():
        warnings.simplefilter('error')
        for method in model.INTEGRATORS:
            model.step(START, 0.1, STRONG, leader=circle, leader_index=LEADER, method=method)
        exploding = SwarmState(0.0, START.positions, 1e150 * np.array(
            [[1.0, 0.5], [-1.0, 0.3], [0.2, -1.0], [0.7, 0.9]]))
        with pytest.raises(ModelError, match='diverged at step 1'):
            model.simulate(exploding, 0.1, 3, STRONG, method='rk4')


def test_a_non_finite_velocity_alone_is_a_divergence():
    # The leader's path gives a nan velocity from t = 0.39 on: after the first step only the
    # velocities are non-finite (semi-implicit Euler reads the path at 0.3, then puts the
    # leader on it at 0.4); that is a divergence too.
    def broken(t):
        position, velocity = circle(t)
        return position, velocity if t < 0.39 else np.full(2, np.nan)

    with pytest.raises(ModelError, match='diverged at step 1'):
        model.simulate(START, 0.1, 2, STRONG, leader=broken, leader_index=LEADER,
                       method='semi_implicit')


def test_leader_index_bounds_and_its_trajectory():
    with pytest.raises(ModelError, match='leader_index 4 out of range for 4 robots'):
        model.step(START, 0.1, STRONG, leader=circle, leader_index=4)
    with pytest.raises(ModelError, match='^leader_index given without a leader trajectory$'):
        model.step(START, 0.1, STRONG, leader_index=0)
    model.step(START, 0.1, STRONG, leader=circle, leader_index=3)  # The last row is valid.


def test_lengths_below_one_are_valid():
    params = MorseParams(lr=0.5, la=0.25)
    assert (params.lr, params.la) == (0.5, 0.25)


def test_cutoff_force_bound_by_hand_where_both_exponentials_count():
    # rc = 3: Ca/la e^{-rc/la} + Cr/lr e^{-rc/lr} with the paper's constants.
    expected = 5.0 / 12.0 * math.exp(-3.0 / 12.0) + 9.0 / 2.0 * math.exp(-3.0 / 2.0)
    assert model.cutoff_force_bound(MorseParams(), 3.0) == pytest.approx(expected, rel=1e-12)


def test_a_robot_beyond_every_cutoff_is_the_last_row():
    # The highest index has no neighbour: its Morse force is zero, the others' are the dense
    # sum without it (numpy's bincount must still give one entry per robot).
    positions = np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 1.5], [50.0, 50.0]])
    still = np.zeros_like(positions)
    cut = accelerations(positions, still, None, STRONG, cutoff=5.0)
    dense = accelerations(positions[:3], still[:3], None, STRONG)
    np.testing.assert_allclose(cut[:3], dense, rtol=0, atol=1e-12)
    np.testing.assert_array_equal(cut[3], [0.0, 0.0])
