"""The controller's pure core: one model step for the followers, settings, leader steering."""

import dataclasses
import math

import numpy as np
import pytest
from site_states import SECOND, states
from swarm_control import control, model, paths, units
from swarm_control.errors import ModelError, ScaleError, SettingsError
from swarm_control.limits import Limits, TurnLimiter
from swarm_control.state_book import StateBook
from swarm_msgs_py.frame_map import FrameMap
from swarm_msgs_py.state_matrix import NO_LEADER

SETTINGS = {'C0': 0.01, 'Cl': 0.005, 'Cr': 9.0, 'Ca': 5.0, 'lr': 2.0, 'la': 12.0,
            'alpha': 0.0, 'beta': 0.2, 'length_scale_m': 0.05, 'time_scale_s': 0.25,
            'max_speed_mps': 0.3, 'max_turn_rate_rps': 3.0, 'arena_min': [0.0, 0.0],
            'arena_max': [3.0, 3.0], 'arena_margin_m': 0.1, 'integrator': 'rk4',
            'cutoff': 0.0, 'stale_timeout_s': 0.5, 'extrapolate_states': True,
            'max_robots': 100, 'input_margin_m': 1.0, 'max_input_speed_mps': 2.0,
            'clock_tolerance_s': 0.5, 'control_point_m': 0.0, 'site_control_points': [],
            'site_frame_maps': [], 'remote_prediction': 'model', 'remote_stale_timeout_s': 2.0}


def test_controller_config_from_values():
    config = control.ControllerConfig.from_values(SETTINGS)
    assert config.params == model.MorseParams()
    assert config.cutoff is None
    assert control.ControllerConfig.from_values({**SETTINGS, 'cutoff': 40.0}).cutoff == 40.0


@pytest.mark.parametrize(('changes', 'error', 'match'), [
    ({'lr': 0.0}, ModelError, 'lr must be > 0'),
    ({'time_scale_s': 0.0}, ScaleError, 'time_scale_s must be finite and > 0'),
    ({'integrator': 'euler'}, SettingsError, 'integrator must be one of'),
    ({'arena_min': [0.0]}, SettingsError, r'must be \[x, y\]'),
    ({'cutoff': -1.0}, SettingsError, 'cutoff must be >= 0'),
    ({'max_turn_rate_rps': math.nan}, SettingsError, 'max_turn_rate_rps must be finite'),
    ({'extrapolate_states': 1}, SettingsError, 'extrapolate_states must be true or false'),
    ({'control_point_m': 0.6}, SettingsError, r'control_point_m must be in \[0, 0.5\]'),
    ({'site_control_points': ['uc']}, SettingsError, "entry 'uc' must be site=metres"),
    ({'site_control_points': ['uc=0.1', 'uc=0.2']}, SettingsError, 'each site once'),
    ({'site_control_points': ['uc=x']}, SettingsError, "entry 'uc=x'"),
    ({'site_frame_maps': ['uc=0,0,0,0']}, SettingsError, 'site_frame_maps: .*scale'),
    ({'site_frame_maps': ['uc=1,0,0']}, SettingsError, "site_frame_maps: .*'uc=1,0,0'"),
    ({'remote_prediction': 'quadratic'}, SettingsError, 'remote_prediction must be one of'),
    ({'remote_stale_timeout_s': 0.0}, SettingsError, 'remote_stale_timeout_s must be > 0'),
])
def test_controller_config_rejects_bad_values(changes, error, match):
    with pytest.raises(error, match=match):
        control.ControllerConfig.from_values({**SETTINGS, **changes})


def test_controller_config_names_missing_settings_and_defaults_extrapolation():
    partial = {name: value for name, value in SETTINGS.items()
               if name not in ('cutoff', 'extrapolate_states', 'control_point_m',
                               'site_control_points', 'site_frame_maps')}
    with pytest.raises(SettingsError, match=r"missing settings \['cutoff'\]"):
        control.ControllerConfig.from_values(partial)
    assert control.ControllerConfig.from_values({**partial, 'cutoff': 0.0}).extrapolate
    assert set(SETTINGS) == set(control.SETTING_NAMES)


def test_follower_commands_match_one_model_step_and_skip_leader_and_remotes():
    scale = units.ModelScale(0.05, 0.25)
    book = StateBook('ucla')
    book.update_local(states('ucla', [0, 1, 2], [[1.0, 1.0], [1.3, 1.0], [1.0, 1.4]],
                             [[0.1, 0.0], [0.0, 0.0], [0.0, 0.05]], leader_id=0))
    book.update_remote(states('uc', [1, 2], [[1.5, 1.5], [1.2, 1.6]]))
    swarm = book.merge(int(10.0 * SECOND), 0.5)
    wide = Limits(max_speed_mps=10.0, max_turn_rate_rps=1000.0)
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
                                        Limits(max_speed_mps=0.01))
    assert (np.hypot(*clamped.velocities.T) <= 0.01 + 1e-12).all()


def test_robots_tracking_control_points_are_modelled_at_them_moving_at_their_commands():
    # Headings 0: each control point lies l ahead in +x. UCLA's robots track 0.05 m ahead,
    # UC's 0.1 m (site_points); UCLA's followers move at their last commands (remembered
    # 10 ms ago), the leader and the remote robots at their measured velocities.
    scale = units.ModelScale(0.05, 0.25)
    book = StateBook('ucla')
    book.update_local(states('ucla', [0, 1, 2], [[1.0, 1.0], [1.3, 1.0], [1.0, 1.4]],
                             [[0.1, 0.0], [0.0, 0.0], [0.0, 0.05]], leader_id=0))
    book.update_remote(states('uc', [1, 2], [[1.5, 1.5], [1.2, 1.6]], [[0.02, 0.0]] * 2))
    swarm = book.merge(int(10.0 * SECOND), 0.5)
    wide = Limits(max_speed_mps=10.0, max_turn_rate_rps=1000.0)
    limiter = TurnLimiter()
    limiter.remember(np.array([1, 2], dtype=np.int32), np.array([[0.05, 0.0], [0.0, 0.04]]),
                     9.99)
    result = control.follower_commands(swarm, model.MorseParams(), scale, 0.05, wide,
                                       limiter=limiter, now_s=10.0, control_point_m=0.05,
                                       site_points={'uc': 0.1})
    points = swarm.positions + np.array([[0.05, 0]] * 3 + [[0.1, 0]] * 2)
    velocities = swarm.velocities.copy()
    velocities[1:3] = [[0.05, 0.0], [0.0, 0.04]]
    x, v = points / 0.05, velocities / 0.2
    leader_x, leader_v = x[0].copy(), v[0].copy()
    expected = model.step(model.SwarmState(0.0, x, v), 0.2, model.MorseParams(),
                          leader=lambda t: (leader_x + leader_v * t, leader_v), leader_index=0)
    np.testing.assert_allclose(result.model_velocities, expected.velocities[1:3] * 0.2)
    np.testing.assert_allclose(control.control_points(swarm, 0.05, {'uc': 0.1}), points)
    # A command older than the limiter's memory is forgotten: the measured velocity again.
    stale = control.follower_commands(swarm, model.MorseParams(), scale, 0.05, wide,
                                      limiter=limiter, now_s=11.5, control_point_m=0.05,
                                      site_points={'uc': 0.1})
    fresh = control.follower_commands(swarm, model.MorseParams(), scale, 0.05, wide,
                                      limiter=TurnLimiter(), now_s=11.5, control_point_m=0.05,
                                      site_points={'uc': 0.1})
    np.testing.assert_allclose(stale.model_velocities, fresh.model_velocities)
    assert not np.allclose(stale.model_velocities, result.model_velocities)
    with pytest.raises(SettingsError, match='control point of uc must be in'):
        control.follower_commands(swarm, model.MorseParams(), scale, 0.05, wide,
                                  site_points={'uc': -0.1})


def test_the_model_runs_in_the_swarm_frame_and_commands_come_back_to_the_arena():
    # UCLA's 1.5 x 2.0 m floor and UC's 2 x 2 m floor (turned a quarter) playing one
    # swarm area: stepping the raw states through the maps is stepping the swarm-frame
    # states with identity maps, and the commands come back in UCLA's own frame.
    ucla_map = FrameMap(1.0, 0.0, (0.0, -0.25))
    uc_map = FrameMap(0.75, math.pi / 2, (1.5, 0.25))
    ucla_pos = np.array([[0.75, 1.0], [1.0, 1.1], [0.6, 1.3]])
    ucla_vel = np.array([[0.1, 0.0], [0.0, 0.02], [0.01, 0.0]])
    uc_pos = np.array([[1.0, 1.1], [0.8, 0.7]])
    uc_vel = np.array([[0.0, 0.05], [0.03, 0.0]])
    limits = Limits(max_speed_mps=10.0, max_turn_rate_rps=1000.0, arena_max=(1.5, 2.0))

    def swarm_of(ucla_p, ucla_v, uc_p, uc_v):
        book = StateBook('ucla')
        book.update_local(states('ucla', [0, 1, 2], ucla_p, ucla_v, leader_id=0))
        book.update_remote(states('uc', [101, 102], uc_p, uc_v))
        return book.merge(int(10.0 * SECOND), 0.5)

    raw = swarm_of(ucla_pos, ucla_vel, uc_pos, uc_vel)
    mapped = control.follower_commands(
        raw, model.MorseParams(), units.ModelScale(), 0.05, limits,
        frame_maps={'ucla': ucla_map, 'uc': uc_map})
    in_swarm = swarm_of(ucla_map.positions(ucla_pos), ucla_map.velocities(ucla_vel),
                        uc_map.positions(uc_pos), uc_map.velocities(uc_vel))
    wide = Limits(max_speed_mps=10.0, max_turn_rate_rps=1000.0, arena_min=(-9.0, -9.0),
                  arena_max=(9.0, 9.0))
    reference = control.follower_commands(in_swarm, model.MorseParams(), units.ModelScale(),
                                          0.05, wide)
    back = ucla_map.inverse()
    np.testing.assert_allclose(mapped.model_velocities,
                               back.velocities(reference.model_velocities))
    np.testing.assert_allclose(mapped.velocities, mapped.model_velocities)
    view = control.to_swarm_frame(raw, raw.positions, raw.velocities,
                                  {'ucla': ucla_map, 'uc': uc_map})
    np.testing.assert_allclose(view.positions, in_swarm.positions)
    assert control.local_frame_map(raw, {'uc': uc_map}) == FrameMap()
    config = control.ControllerConfig.from_values(
        {**SETTINGS, 'site_frame_maps': ['ucla=1,0,0,-0.25', f'uc={uc_map.text()}']})
    assert config.frame_maps == {'ucla': ucla_map, 'uc': uc_map}


def test_follower_commands_without_a_leader_flock():
    book = StateBook('uc')
    book.update_local(states('uc', [4, 5], [[1.0, 1.0], [1.1, 1.0]]))
    swarm = book.merge(int(10.0 * SECOND), 0.5)
    holonomic = Limits(max_turn_rate_rps=1000.0)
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
    with pytest.raises(SettingsError, match='gain_per_s must be >= 0'):
        control.leader_velocity(circle, 0.0, np.zeros(2), -1.0, 0.3)


@pytest.mark.parametrize(('local_ids', 'leader', 'remote_ids'), [
    ([], NO_LEADER, None), ([0], 0, None), ([], NO_LEADER, [1, 2])])
def test_sites_without_followers_get_no_commands(local_ids, leader, remote_ids):
    book = StateBook('ucla')
    book.update_local(states('ucla', local_ids, [[1.0, 1.0 + k] for k in local_ids],
                             leader_id=leader))
    if remote_ids:
        book.update_remote(states('uc', remote_ids, [[2.0, 1.0 + k] for k in remote_ids]))
    swarm = book.merge(int(10.0 * SECOND), 0.5)
    result = control.follower_commands(swarm, model.MorseParams(), units.ModelScale(), 0.05,
                                       Limits())
    assert result.ids.size == 0 and result.velocities.shape == (0, 2)


def test_a_step_with_non_finite_commands_raises_and_leaves_the_limiter_as_it_was():
    # vx = 1e300 is finite (it passes the message validation) but overflows the model.
    scale = units.ModelScale(0.05, 0.25)
    limiter = TurnLimiter()
    book = StateBook('ucla')
    book.update_local(states('ucla', [0, 1], [[1.0, 1.0], [1.3, 1.0]], [[0.1, 0.0], [0.0, 0.1]]))
    swarm = book.merge(int(10.0 * SECOND), 0.5)
    control.follower_commands(swarm, model.MorseParams(), scale, 0.05, Limits(),
                              limiter=limiter, now_s=10.0)
    remembered = limiter.headings()
    assert sorted(remembered) == [0, 1]
    book.update_local(states('ucla', [0, 1], [[1.0, 1.0], [1.3, 1.0]], [[1e300, 0.0], [0.0, 0.1]],
                             stamp_s=10.05))
    swarm = book.merge(int(10.05 * SECOND), 0.5)
    with np.errstate(all='ignore'), pytest.raises(ModelError, match='non-finite commands'):
        control.follower_commands(swarm, model.MorseParams(), scale, 0.05, Limits(),
                                  limiter=limiter, now_s=10.05)
    assert limiter.headings() == remembered


def test_controller_config_builds_the_plausibility_limits_on_the_arena():
    config = control.ControllerConfig.from_values(
        {**SETTINGS, 'arena_max': [4.0, 2.0], 'max_robots': 7, 'clock_tolerance_s': 0.1})
    assert config.plausibility.arena_max == (4.0, 2.0)
    assert (config.plausibility.max_robots, config.plausibility.clock_tolerance_s) == (7, 0.1)
    partial = {k: v for k, v in SETTINGS.items() if k not in control.OPTIONAL_SETTINGS}
    assert control.ControllerConfig.from_values(partial).plausibility.max_robots == 100
    with pytest.raises(SettingsError, match='max_robots must be an integer'):
        control.ControllerConfig.from_values({**SETTINGS, 'max_robots': 2.5})


@pytest.mark.parametrize(('changes', 'merge_extrapolates', 'predict'), [
    ({}, False, 'model'),
    ({'remote_prediction': 'model_remote'}, False, 'model_remote'),
    ({'remote_prediction': 'linear'}, True, None),
    ({'extrapolate_states': False}, False, None),
])
def test_the_config_says_who_predicts(changes, merge_extrapolates, predict):
    config = control.ControllerConfig.from_values({**SETTINGS, **changes})
    assert config.merge_extrapolates is merge_extrapolates
    assert config.predict == predict


def delayed_book():
    """Return a book of UCLA's robots at 20 Hz for 1 s and a UC matrix 0.5 s old."""
    book = StateBook('ucla')
    for step in range(21):
        t = 10.0 + 0.05 * step
        book.update_local(states('ucla', [0, 1], [[1.0 + 0.1 * t - 1.0, 1.0], [1.2, 1.2]],
                                 [[0.1, 0.0], [0.0, 0.0]], stamp_s=t, leader_id=0))
    book.update_remote(states('uc', [1, 2], [[1.5, 1.3], [1.3, 1.6]], [[-0.1, 0.0], [0.0, 0.0]],
                              stamp_s=10.5))
    return book


def test_follower_commands_predict_remote_rows_as_asked():
    scale = units.ModelScale(0.05, 0.25)
    wide = Limits(max_speed_mps=10.0, max_turn_rate_rps=1000.0)
    now = int(11.0 * SECOND)
    book = delayed_book()
    raw = book.merge(now, 0.5, remote_stale_timeout_s=2.0)
    np.testing.assert_allclose(raw.ages, [0.0, 0.0, 0.5, 0.5], atol=1e-9)
    assert raw.local_past is not None
    extrapolated = book.merge(now, 0.5, extrapolate=True, remote_stale_timeout_s=2.0)

    def commands(swarm, predict):
        return control.follower_commands(swarm, model.MorseParams(), scale, 0.05, wide,
                                         predict=predict).velocities

    np.testing.assert_allclose(commands(raw, 'linear'), commands(extrapolated, None))
    by_model = commands(raw, 'model')
    assert not np.allclose(by_model, commands(raw, 'linear'))
    assert not np.allclose(by_model, commands(raw, 'model_remote'))
    # Without a local matrix as old as the remote one, the model predicts the remote rows alone.
    without_history = dataclasses.replace(raw, local_past=None)
    np.testing.assert_allclose(commands(without_history, 'model'),
                               commands(raw, 'model_remote'))
    with pytest.raises(SettingsError, match='predict must be one of'):
        commands(raw, 'quadratic')
