"""Predicting delayed states to now: by the model, and along straight lines."""

import numpy as np
import pytest
from swarm_control import model, prediction
from swarm_control.errors import ModelError

PARAMS = model.MorseParams()


def swarm_history(steps=60, dt=0.2):
    """Return a leaderless flock of six robots that meet and turn: positions, velocities."""
    positions = np.array([[0.0, 0.0], [4.0, 0.5], [8.0, -0.5], [0.5, 5.0], [4.5, 6.0],
                          [9.0, 5.0]])
    velocities = np.array([[1.0, 0.5], [-0.5, 1.0], [-1.0, 0.0], [0.5, -1.0], [0.0, -1.0],
                           [-1.0, -0.5]])
    _, xs, vs = model.simulate(model.SwarmState(0.0, positions, velocities), dt, steps, PARAMS,
                               method='semi_implicit')
    return xs, vs


def test_the_model_predicts_turning_robots_better_than_straight_lines():
    xs, vs = swarm_history()
    now, lag = 40, 10  # two model time units old: 0.5 s at the default scales
    remote = np.array([False, False, False, True, True, True])
    positions = np.where(remote[:, None], xs[now - lag], xs[now])
    velocities = np.where(remote[:, None], vs[now - lag], vs[now])
    ages = np.where(remote, lag * 0.2, 0.0)
    predicted, predicted_v = prediction.predict_with_model(
        positions, velocities, ages, remote, PARAMS, leader_index=None, max_step=0.2)
    linear = prediction.extrapolate_linear(positions, velocities, ages)
    model_error = np.abs(predicted - xs[now])[remote].max()
    linear_error = np.abs(linear - xs[now])[remote].max()
    assert linear_error > 0.3  # they do turn
    assert model_error < 0.2 * linear_error
    assert np.abs(predicted_v - vs[now])[remote].max() < 0.2 * np.abs(
        velocities - vs[now])[remote].max()
    # Rows not integrated stay where they are known now.
    np.testing.assert_array_equal(predicted[~remote], xs[now][~remote])


def test_the_whole_swarm_from_one_snapshot_is_the_model_run_itself():
    xs, vs = swarm_history()
    now, lag = 40, 10
    every = np.ones(6, dtype=bool)
    predicted, _ = prediction.predict_with_model(
        xs[now - lag], vs[now - lag], np.full(6, lag * 0.2), every, PARAMS,
        leader_index=None, max_step=0.2)
    np.testing.assert_allclose(predicted, xs[now], atol=1e-9)


def test_the_leader_and_rows_not_integrated_move_along_their_velocities():
    positions = np.array([[0.0, 0.0], [3.0, 0.0], [0.0, 3.0]])
    velocities = np.array([[1.0, 0.0], [0.0, 1.0], [0.5, 0.5]])
    ages = np.array([1.0, 0.5, 0.3])
    predicted, predicted_v = prediction.predict_with_model(
        positions, velocities, ages, np.array([True, False, True]), PARAMS, leader_index=0,
        max_step=0.2)
    np.testing.assert_allclose(predicted[:2], [[1.0, 0.0], [3.0, 0.5]])
    np.testing.assert_array_equal(predicted_v[:2], velocities[:2])
    assert not np.allclose(predicted[2], positions[2] + 0.3 * velocities[2])


def test_rows_start_at_their_own_stamps():
    # Row 1 is known only from 0.4 model time before now: it must not move before that.
    positions = np.array([[0.0, 0.0], [10.0, 0.0]])
    velocities = np.zeros((2, 2))
    ages = np.array([1.0, 0.4])
    predicted, _ = prediction.predict_with_model(
        positions, velocities, ages, np.array([True, True]), PARAMS, leader_index=None,
        max_step=0.1)
    alone, _ = prediction.predict_with_model(
        positions[1:], velocities[1:], ages[1:], np.array([True]), PARAMS,
        leader_index=None, max_step=0.1)
    # A lone robot at rest stays; with the other it is pulled by it for 0.4 only.
    np.testing.assert_allclose(alone, positions[1:])
    shift = predicted[1] - positions[1]
    assert 0.0 > shift[0] > -0.5 * 0.4 ** 2 * 5.0  # under the largest Morse pull over 0.4


def test_integrated_robots_keep_to_the_speed_limit():
    # Two robots far from each other's repulsion, pulled together: without a limit they
    # would exceed it within the age.
    positions = np.array([[0.0, 0.0], [30.0, 0.0]])
    velocities = np.array([[1.4, 0.0], [-1.4, 0.0]])
    params = PARAMS.replace(Ca=50.0, beta=0.0)  # no friction to slow them
    _, free = prediction.predict_with_model(
        positions, velocities, np.full(2, 2.0), np.ones(2, dtype=bool), params,
        leader_index=None, max_step=0.2)
    _, held = prediction.predict_with_model(
        positions, velocities, np.full(2, 2.0), np.ones(2, dtype=bool), params,
        leader_index=None, max_step=0.2, max_speed=1.5)
    assert np.hypot(*free.T).max() > 1.6
    np.testing.assert_allclose(np.hypot(*held.T), 1.5)


@pytest.mark.parametrize(('change', 'match'), [
    ({'ages': np.array([0.1, -0.1])}, 'ages must be finite and >= 0'),
    ({'ages': np.array([0.1])}, 'ages and integrated must be'),
    ({'max_step': 0.0}, 'max_step must be finite and > 0'),
    ({'max_speed': 0.0}, 'max_speed must be > 0'),
    ({'positions': np.zeros((2, 3))}, 'positions and velocities must be'),
])
def test_bad_inputs_are_refused_by_name(change, match):
    arguments = {'positions': np.zeros((2, 2)), 'velocities': np.zeros((2, 2)),
                 'ages': np.array([0.1, 0.1]), 'integrated': np.array([True, True]),
                 'params': PARAMS, 'leader_index': None, 'max_step': 0.2, **change}
    with pytest.raises(ModelError, match=match):
        prediction.predict_with_model(**arguments)
