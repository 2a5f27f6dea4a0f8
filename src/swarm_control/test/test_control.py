"""The controller's pure core: merging, staleness, limits, commands, settings, leader steering."""

import math

import numpy as np
import pytest
from swarm_control import control, model, paths, units
from swarm_msgs_py.state_matrix import NO_LEADER, SiteStates

SECOND = 1_000_000_000


def states(site, ids, positions, velocities=None, stamp_s=10.0, leader_id=NO_LEADER):
    positions = np.asarray(positions, dtype=float).reshape(-1, 2)
    velocities = (np.zeros_like(positions) if velocities is None
                  else np.asarray(velocities, dtype=float).reshape(-1, 2))
    return SiteStates.from_columns(
        site=site, seq=0, stamp_ns=int(stamp_s * SECOND), frame_id='arena', ids=ids,
        x=positions[:, 0], y=positions[:, 1], vx=velocities[:, 0], vy=velocities[:, 1],
        theta=np.zeros(len(ids)), leader_id=leader_id)


def test_merge_local_first_then_remote_sites_with_the_leader_found():
    book = control.StateBook('ucla')
    book.update_local(states('ucla', [0, 1], [[1, 1], [2, 2]], leader_id=0))
    book.update_remote(states('uc', [0, 5, 7], [[3, 3], [4, 4], [5, 5]]))
    swarm = book.merge(int(10.1 * SECOND), 0.5)
    assert swarm.sites == ('ucla', 'ucla', 'uc', 'uc', 'uc')
    assert swarm.ids.tolist() == [0, 1, 0, 5, 7]
    assert swarm.local.tolist() == [True, True, False, False, False]
    assert swarm.leader_index == 0
    assert (swarm.local_count, swarm.remote_count) == (2, 3)
    assert swarm.stale == {}


def test_leader_from_a_remote_site():
    book = control.StateBook('uc')
    book.update_local(states('uc', [3, 4], [[1, 1], [2, 2]]))
    book.update_remote(states('ucla', [0, 1], [[3, 3], [4, 4]], leader_id=1))
    swarm = book.merge(int(10.0 * SECOND), 0.5)
    assert swarm.leader_index == 3
    assert swarm.sites[3] == 'ucla' and swarm.ids[3] == 1


def test_stale_remote_sites_are_left_out_and_reported():
    book = control.StateBook('ucla')
    book.update_local(states('ucla', [0], [[1, 1]], stamp_s=10.0))
    book.update_remote(states('uc', [0], [[2, 2]], stamp_s=9.0, leader_id=0))
    book.update_remote(states('gt', [0], [[3, 3]], stamp_s=9.9))
    swarm = book.merge(int(10.2 * SECOND), 0.5)
    assert swarm.sites == ('ucla', 'gt')
    assert swarm.leader_index is None
    assert swarm.stale == {'uc': pytest.approx(1.2)}


def test_extrapolation_predicts_positions_to_now():
    book = control.StateBook('ucla')
    book.update_local(states('ucla', [0], [[1.0, 1.0]], [[0.1, 0.0]], stamp_s=10.0))
    book.update_remote(states('uc', [0], [[2.0, 2.0]], [[0.0, -0.2]], stamp_s=9.8))
    swarm = book.merge(int(10.05 * SECOND), 0.5, extrapolate=True)
    np.testing.assert_allclose(swarm.positions, [[1.005, 1.0], [2.0, 1.95]])
    plain = book.merge(int(10.05 * SECOND), 0.5)
    np.testing.assert_allclose(plain.positions, [[1.0, 1.0], [2.0, 2.0]])


def test_stale_or_missing_local_states_skip_the_step():
    book = control.StateBook('ucla')
    assert book.merge(0, 0.5) is None
    book.update_local(states('ucla', [0], [[1, 1]], stamp_s=10.0))
    assert book.merge(int(11.0 * SECOND), 0.5) is None
    assert book.stale_ages == {'ucla': pytest.approx(1.0)}


def test_older_matrices_and_remote_claims_of_the_local_site_are_ignored():
    book = control.StateBook('ucla')
    assert book.update_local(states('ucla', [0], [[1, 1]], stamp_s=10.0))
    assert not book.update_local(states('ucla', [0], [[9, 9]], stamp_s=9.0))
    assert book.update_remote(states('uc', [0], [[2, 2]], stamp_s=10.0))
    assert not book.update_remote(states('uc', [0], [[8, 8]], stamp_s=9.5))
    assert not book.update_remote(states('ucla', [0], [[7, 7]], stamp_s=10.5))
    swarm = book.merge(int(10.0 * SECOND), 0.5)
    np.testing.assert_allclose(swarm.positions, [[1, 1], [2, 2]])
    assert book.known_sites == ['ucla', 'uc']


LIMITS = control.Limits(max_speed_mps=0.3, max_turn_rate_rps=2.0, arena_min=(0.0, 0.0),
                        arena_max=(3.0, 3.0), arena_margin_m=0.1)


def test_speed_is_clamped_keeping_the_direction():
    heading = math.atan2(0.8, 0.6)
    out = control.limit_commands(np.array([[1.5, 1.5]]), np.array([heading]),
                                 np.array([[0.6, 0.8]]), LIMITS, 0.05)
    np.testing.assert_allclose(out, [[0.18, 0.24]])


def test_turn_rate_limits_the_heading_change_per_period():
    # Reference along +x, asked to go along +y: may turn 2 rad/s x 0.05 s = 0.1 rad.
    out = control.limit_commands(np.array([[1.5, 1.5]]), np.zeros(1),
                                 np.array([[0.0, 0.2]]), LIMITS, 0.05)
    assert math.atan2(out[0, 1], out[0, 0]) == pytest.approx(0.1)
    assert np.hypot(*out[0]) == pytest.approx(0.2)
    out = control.limit_commands(np.array([[1.5, 1.5]]), np.array([math.pi]),
                                 np.array([[0.1, 0.0]]), LIMITS, 0.05)
    assert abs(math.atan2(out[0, 1], out[0, 0])) == pytest.approx(math.pi - 0.1)


def test_turn_limiter_counts_from_the_last_command_then_the_measured_heading():
    limiter = control.TurnLimiter(memory_s=1.0)
    ids = np.array([1, 2], dtype=np.int32)
    velocities = np.array([[0.2, 0.0], [0.0, 0.0]])
    theta = np.array([0.3, -1.0])
    # Nothing remembered: robot 1 moves (its velocity's direction), robot 2 is still (theta).
    np.testing.assert_allclose(limiter.references(ids, velocities, theta, 10.0), [0.0, -1.0])
    limiter.remember(ids, np.array([[0.0, 0.1], [0.0, 0.0]]), 10.0)
    # Robot 1's last command points along +y; robot 2's was a stop, which has no heading.
    np.testing.assert_allclose(limiter.references(ids, velocities, theta, 10.5),
                               [math.pi / 2, -1.0])
    np.testing.assert_allclose(limiter.references(ids, velocities, theta, 11.6), [0.0, -1.0])
    with pytest.raises(control.ControlError, match='memory_s must be finite and > 0'):
        control.TurnLimiter(memory_s=0.0)


def test_commands_turn_at_the_limit_over_successive_periods():
    limiter = control.TurnLimiter()
    ids = np.array([4], dtype=np.int32)
    headings = []
    for k in range(5):
        reference = limiter.references(ids, np.array([[0.2, 0.0]]), np.zeros(1), k * 0.05)
        out = control.limit_commands(np.array([[1.5, 1.5]]), reference,
                                     np.array([[-0.2, 0.0]]), LIMITS, 0.05)
        limiter.remember(ids, out, k * 0.05)
        headings.append(math.atan2(out[0, 1], out[0, 0]))
    np.testing.assert_allclose(np.abs(headings), 0.1 * np.arange(1, 6), atol=1e-12)


def test_arena_walls_remove_outward_velocity_and_send_escapees_back():
    positions = np.array([[0.05, 1.5], [2.95, 2.95], [-0.2, 1.5], [1.5, 3.3], [1.5, 1.5]])
    desired = np.array([[-0.1, 0.1], [0.1, 0.1], [-0.1, 0.0], [0.0, 0.2], [-0.1, 0.0]])
    references = np.arctan2(desired[:, 1], desired[:, 0])
    out = control.limit_commands(positions, references, desired, LIMITS, 0.05)
    np.testing.assert_allclose(out[0], [0.0, 0.1])
    np.testing.assert_allclose(out[1], [0.0, 0.0])
    assert out[2, 0] >= 0.25 * 0.3 - 1e-12
    assert out[3, 1] <= -0.25 * 0.3 + 1e-12
    np.testing.assert_allclose(out[4], [-0.1, 0.0], atol=1e-12)
    assert (np.hypot(*out.T) <= 0.3 + 1e-12).all()


@pytest.mark.parametrize(('changes', 'match'), [
    ({'max_speed_mps': 0.0}, 'max_speed_mps must be finite and > 0'),
    ({'arena_min': (3.0, 0.0)}, 'must be below arena_max'),
    ({'arena_margin_m': 2.0}, 'leaves no room'),
])
def test_bad_limits_are_rejected(changes, match):
    values = {'max_speed_mps': 0.3, 'max_turn_rate_rps': 1.0, 'arena_min': (0.0, 0.0),
              'arena_max': (3.0, 3.0), 'arena_margin_m': 0.1, **changes}
    with pytest.raises(control.ControlError, match=match):
        control.Limits(**values)


SETTINGS = {'C0': 0.01, 'Cl': 0.005, 'Cr': 9.0, 'Ca': 5.0, 'lr': 2.0, 'la': 12.0,
            'alpha': 0.0, 'beta': 0.2, 'length_scale_m': 0.05, 'time_scale_s': 0.25,
            'max_speed_mps': 0.3, 'max_turn_rate_rps': 3.0, 'arena_min': [0.0, 0.0],
            'arena_max': [3.0, 3.0], 'arena_margin_m': 0.1, 'integrator': 'rk4',
            'cutoff': 0.0, 'stale_timeout_s': 0.5, 'extrapolate_states': True}


def test_controller_config_from_values():
    config = control.ControllerConfig.from_values(SETTINGS)
    assert config.params == model.MorseParams()
    assert config.cutoff is None
    assert control.ControllerConfig.from_values({**SETTINGS, 'cutoff': 40.0}).cutoff == 40.0


@pytest.mark.parametrize(('changes', 'match'), [
    ({'lr': 0.0}, 'lr must be > 0'),
    ({'time_scale_s': 0.0}, 'time_scale_s must be finite and > 0'),
    ({'integrator': 'euler'}, 'integrator must be one of'),
    ({'arena_min': [0.0]}, r'must be \[x, y\]'),
    ({'cutoff': -1.0}, 'cutoff must be >= 0'),
    ({'max_turn_rate_rps': math.nan}, 'max_turn_rate_rps must be finite'),
    ({'extrapolate_states': 1}, 'extrapolate_states must be true or false'),
])
def test_controller_config_rejects_bad_values(changes, match):
    with pytest.raises(control.ControlError, match=match):
        control.ControllerConfig.from_values({**SETTINGS, **changes})


def test_follower_commands_match_one_model_step_and_skip_leader_and_remotes():
    scale = units.ModelScale(0.05, 0.25)
    book = control.StateBook('ucla')
    book.update_local(states('ucla', [0, 1, 2], [[1.0, 1.0], [1.3, 1.0], [1.0, 1.4]],
                             [[0.1, 0.0], [0.0, 0.0], [0.0, 0.05]], leader_id=0))
    book.update_remote(states('uc', [1, 2], [[1.5, 1.5], [1.2, 1.6]]))
    swarm = book.merge(int(10.0 * SECOND), 0.5)
    wide = control.Limits(max_speed_mps=10.0, max_turn_rate_rps=1000.0)
    result = control.follower_commands(swarm, model.MorseParams(), scale, 0.05, wide)
    assert result.ids.tolist() == [1, 2]
    x = swarm.positions / 0.05
    v = swarm.velocities / 0.2
    leader_x, leader_v = x[0].copy(), v[0].copy()
    expected = model.step(model.SwarmState(0.0, x, v), 0.2, model.MorseParams(),
                          leader=lambda t: (leader_x + leader_v * t, leader_v), leader_index=0)
    np.testing.assert_allclose(result.model_velocities, expected.velocities[1:3] * 0.2)
    np.testing.assert_allclose(result.velocities, result.model_velocities)
    clamped = control.follower_commands(swarm, model.MorseParams(), scale, 0.05,
                                        control.Limits(max_speed_mps=0.01))
    assert (np.hypot(*clamped.velocities.T) <= 0.01 + 1e-12).all()


def test_follower_commands_without_a_leader_flock():
    book = control.StateBook('uc')
    book.update_local(states('uc', [4, 5], [[1.0, 1.0], [1.1, 1.0]]))
    swarm = book.merge(int(10.0 * SECOND), 0.5)
    holonomic = control.Limits(max_turn_rate_rps=1000.0)
    result = control.follower_commands(swarm, model.MorseParams(), units.ModelScale(), 0.05,
                                       holonomic)
    assert result.ids.tolist() == [4, 5]
    assert result.velocities[0, 0] < 0 < result.velocities[1, 0]  # 2 units apart: repel


def test_leader_velocity_feeds_forward_and_corrects():
    circle = paths.CirclePath(center=[1.5, 1.5], radius=1.0, speed=0.2)
    on_path = control.leader_velocity(circle, 0.0, np.array([2.5, 1.5]), 1.0, 0.3)
    np.testing.assert_allclose(on_path, [0.0, 0.2], atol=1e-12)
    behind = control.leader_velocity(circle, 0.0, np.array([2.4, 1.5]), 1.0, 0.3)
    np.testing.assert_allclose(behind, [0.1, 0.2], atol=1e-12)
    far = control.leader_velocity(circle, 0.0, np.array([0.0, 0.0]), 1.0, 0.3)
    assert np.hypot(*far) == pytest.approx(0.3)
    with pytest.raises(control.ControlError, match='gain_per_s must be >= 0'):
        control.leader_velocity(circle, 0.0, np.zeros(2), -1.0, 0.3)


@pytest.mark.parametrize(('local_ids', 'leader', 'remote_ids'), [
    ([], NO_LEADER, None), ([0], 0, None), ([], NO_LEADER, [1, 2])])
def test_sites_without_followers_get_no_commands(local_ids, leader, remote_ids):
    book = control.StateBook('ucla')
    book.update_local(states('ucla', local_ids, [[1.0, 1.0 + k] for k in local_ids],
                             leader_id=leader))
    if remote_ids:
        book.update_remote(states('uc', remote_ids, [[2.0, 1.0 + k] for k in remote_ids]))
    swarm = book.merge(int(10.0 * SECOND), 0.5)
    result = control.follower_commands(swarm, model.MorseParams(), units.ModelScale(), 0.05,
                                       control.Limits())
    assert result.ids.size == 0 and result.velocities.shape == (0, 2)
