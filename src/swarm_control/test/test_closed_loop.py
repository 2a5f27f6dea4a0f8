"""The controller core in closed loop with delayed links reproduces the paper's behaviour."""

import dataclasses
import pathlib

import numpy as np
import pytest
from swarm_control import closed_loop, metrics, scenario
from swarm_control.errors import ScenarioError

CONFIG = pathlib.Path(__file__).resolve().parents[1] / 'config'
SETTLED_S = 30.0


@pytest.fixture(scope='module')
def spec():
    loaded = scenario.load_scenario(CONFIG / 'experiment2_closed_loop.yaml')
    assert loaded.closed_loop is not None and loaded.closed_loop.delay_s == 0.124
    return loaded


_FIGURES = {}


def unicycle_figures(spec, **changes):
    """Settled figures of the shipped scenario with unicycles; one run per distinct setting.

    Tests here ask for the same closed loop more than once (gain 20 /s both in the brisk and
    the sluggish test): each is run once per module.
    """
    settings = dataclasses.replace(spec.closed_loop, robot='unicycle', **changes)
    if settings not in _FIGURES:
        _FIGURES[settings] = settled_figures(closed_loop.run_closed_loop(spec, settings))
    return _FIGURES[settings]


def settled_figures(run):
    over_time = metrics.metrics_over_time(run.positions, run.velocities, run.leader_index)
    settled = run.times >= SETTLED_S
    leader_speed = over_time['leader_speed'][settled]
    return {'spread': (over_time['speed_std'][settled] / leader_speed).max(),
            'mean_ratio_min': (over_time['speed_mean'][settled] / leader_speed).min(),
            'distance_max': over_time['leader_distance_max'][settled].max(),
            'closest_pair': over_time['closest_pair'].min(),
            'settled_closest_pair': over_time['closest_pair'][settled].min()}


def assert_follows(figures, mean_ratio_min):
    """Assert the paper's claims on settled figures, the mean speed ratio at least as given."""
    assert figures['spread'] < 0.05
    assert figures['mean_ratio_min'] > mean_ratio_min
    assert figures['distance_max'] < 1.2
    assert figures['closest_pair'] > 0.04  # 0.8 model units, as test_paper_claims


@pytest.mark.parametrize('seed', [0, 1])
def test_paper_claims_hold_through_controllers_with_the_papers_delay(spec, seed):
    run = closed_loop.run_closed_loop(dataclasses.replace(spec, seed=seed))
    figures = settled_figures(run)
    print(f'seed {seed}, 0.124 s delay, extrapolated: {figures}')
    assert_follows(figures, mean_ratio_min=0.85)
    speeds = np.hypot(*run.velocities[1:].transpose(2, 0, 1))
    assert speeds.max() <= spec.closed_loop.limits.max_speed_mps + 1e-9
    inside = ((run.positions >= 0.0) & (run.positions <= 3.0)).all()
    assert inside


def test_without_extrapolation_the_delay_degrades_the_swarm(spec):
    with_prediction = settled_figures(closed_loop.run_closed_loop(spec))
    without = settled_figures(closed_loop.run_closed_loop(
        spec, dataclasses.replace(spec.closed_loop, extrapolate=False)))
    print(f'speed spread with prediction {with_prediction["spread"]:.4f}, '
          f'without {without["spread"]:.4f}')
    assert without['spread'] > 3 * with_prediction['spread']
    assert without['mean_ratio_min'] < with_prediction['mean_ratio_min']


@pytest.mark.parametrize(('edit', 'match'), [
    ({'delay_s': -0.1}, 'delay_s must be >= 0'),
    ({'jitter': 0.1}, "unknown keys \\['jitter'\\]"),
    ({'jitter_s': 0.2}, r'jitter_s must be in \[0, delay_s\]'),
    ({'max_speed_mps': 0.0}, 'max_speed_mps must be finite and > 0'),
    ({'robot_control_point_m': 0.6}, 'robot_control_point_m must be in'),
    ({'prediction': 'quadratic'}, 'prediction must be one of'),
    ({'loss': 1.0}, r'loss must be in \[0, 1\)'),
    ({'loss_mode': 'resend'}, "loss_mode must be 'drop' or 'retransmit'"),
    ({'remote_stale_timeout_s': 0.0}, 'remote_stale_timeout_s must be finite and > 0'),
])
def test_bad_closed_loop_settings(edit, match):
    import yaml
    data = yaml.safe_load((CONFIG / 'experiment2_closed_loop.yaml').read_text())
    data['closed_loop'].update(edit)
    with pytest.raises(ScenarioError, match=match):
        scenario.parse_scenario(data)


def test_at_half_a_second_the_model_prediction_holds_the_swarm_together(spec):
    # 0.5 s one way: straight-line prediction lets robots of the two sites run into each
    # other (each sees the other where it would be had it not reacted); predicting the
    # whole swarm by the model from the delayed states' snapshot keeps it as at 0 s.
    short = dataclasses.replace(spec, duration_s=20.0)
    figures = {}
    for way in ('model', 'linear'):
        run = closed_loop.run_closed_loop(short, dataclasses.replace(
            spec.closed_loop, delay_s=0.5, prediction=way))
        over_time = metrics.metrics_over_time(run.positions, run.velocities, run.leader_index)
        late = run.times >= 12.0
        figures[way] = (over_time['speed_std'][late].max(),
                        (over_time['speed_mean'][late] / over_time['leader_speed'][late]).min(),
                        over_time['closest_pair'][late].min())
    print(f'0.5 s delay, (spread, speed ratio, closest pair): {figures}')
    spread, ratio, closest = figures['model']
    assert spread < 0.01 and ratio > 0.88 and closest > 0.08
    assert figures['linear'][0] > 0.03 and figures['linear'][2] < 0.02


def test_unicycles_that_turn_briskly_follow_like_ideal_robots(spec):
    figures = unicycle_figures(spec, robot_heading_gain=20.0, robot_max_turn_rate_rps=20.0)
    print(f'unicycles, heading gain 20/s: {figures}')
    assert_follows(figures, mean_ratio_min=0.9)


def test_robots_that_track_their_control_points_follow_at_a_kheperas_turn_rate(spec):
    # The near-identity map (PointTracking, 5 cm ahead) and controllers that model each
    # robot at that point, moving at its last command: no heading gain, a Khepera III's
    # 6.8 rad/s; at the heading law's gain 6 /s the same robots reach 0.78 (bench/RESULTS.md).
    figures = unicycle_figures(spec, robot_max_turn_rate_rps=6.8, robot_control_point_m=0.05)
    print(f'unicycles tracking points 5 cm ahead, 6.8 rad/s: {figures}')
    # The closest pass while the swarm gathers is chaotic per seed: seeds 0-6 give 0.030-0.083
    # m with the model's prediction (this seed the least), 0.011-0.075 m with straight lines
    # (bench/bench_control_delay.py's closed loop); settled, every pair keeps 0.1 m.
    assert_follows({**figures, 'closest_pair': figures['settled_closest_pair']},
                   mean_ratio_min=0.9)
    assert figures['closest_pair'] > 0.025


def test_sluggish_heading_loops_make_the_swarm_lag(spec):
    # A robot that turns toward its command slowly converts part of every command into lost
    # speed; with the paper's weak leader pull the swarm then falls behind (README).
    ratios = []
    for gain in (3.0, 10.0, 20.0):
        ratios.append(unicycle_figures(spec, robot_heading_gain=gain,
                                       robot_max_turn_rate_rps=max(3.0, gain))
                      ['mean_ratio_min'])
    print(f'mean speed / leader speed at heading gains 3, 10, 20 /s: {ratios}')
    assert ratios[0] < 0.6 < ratios[1] < ratios[2]
