"""The paper's claims on the model: two sites of ten robots and a leader on a circle.

From random non-overlapping starts the followers converge to a compact swarm that follows the
leader, their speeds converge to a common magnitude near the leader's, and no two robots come
closer than a set distance. Runs the shipped scenario (config/experiment2.yaml: the
controller's default scales, 20 Hz steps) over several seeds and both integrators.
"""

import dataclasses
import pathlib

import numpy as np
import pytest
from swarm_control import metrics, scenario

SCENARIO = pathlib.Path(__file__).resolve().parents[1] / 'config' / 'experiment2.yaml'
SETTLED_S = 30.0              # claims are checked from here to the end (60 s)
LEADER_DISTANCE_MAX_M = 1.2   # 24 model units: a few Morse attraction lengths
SPEED_SPREAD_MAX = 0.05       # std of follower speeds / leader speed
CLOSEST_PAIR_MIN_M = 0.04     # 0.8 model units
SWARM_RADIUS_MAX_M = 0.6


@pytest.fixture(scope='module')
def base():
    return scenario.load_scenario(SCENARIO)


@pytest.mark.parametrize('integrator', ['rk4', 'semi_implicit'])
@pytest.mark.parametrize('seed', [0, 1, 2, 3])
def test_swarm_converges_follows_leader_and_keeps_its_distance(base, integrator, seed):
    run = scenario.run(dataclasses.replace(base, seed=seed, integrator=integrator))
    assert run.sites.count('ucla') == 11 and run.sites.count('uc') == 10
    over_time = metrics.metrics_over_time(run.positions, run.velocities, run.leader_index)
    settled = run.times >= SETTLED_S
    followers = np.arange(len(run.sites)) != run.leader_index

    start = run.positions[0, followers]
    assert metrics.closest_pair_distance(start) >= base.min_separation_m

    distance_max = over_time['leader_distance_max'][settled].max()
    assert distance_max < LEADER_DISTANCE_MAX_M, f'max distance to the leader {distance_max}'

    centroid = run.positions[:, followers].mean(axis=1)
    radius = np.hypot(*(run.positions[:, followers] - centroid[:, None]).transpose(2, 0, 1))
    assert radius[settled].max() < SWARM_RADIUS_MAX_M
    assert radius[settled].max() < radius[0].max()

    leader_speed = over_time['leader_speed'][settled]
    spread = over_time['speed_std'][settled] / leader_speed
    mean_ratio = over_time['speed_mean'][settled] / leader_speed
    print(f'seed {seed} {integrator}: speed std / leader speed <= {spread.max():.4f}, '
          f'mean / leader speed {mean_ratio.min():.3f}..{mean_ratio.max():.3f}, '
          f'max distance to leader {distance_max:.3f} m, '
          f'closest pair {over_time["closest_pair"].min():.3f} m')
    assert spread.max() < SPEED_SPREAD_MAX
    assert mean_ratio.min() > 0.85 and mean_ratio.max() < 1.05

    # The swarm goes round with the leader: its centroid sweeps more than one lap.
    center = base.leader_path.position(0.0) - [base.leader_path.radius, 0.0]
    angle = np.unwrap(np.arctan2(centroid[:, 1] - center[1], centroid[:, 0] - center[0]))
    assert angle[-1] - angle[0] > 2 * np.pi

    assert over_time['closest_pair'].min() > CLOSEST_PAIR_MIN_M


def test_without_a_leader_the_swarm_flocks_compactly(base):
    spec = dataclasses.replace(base, leader_site=None, leader_path=None, seed=5)
    run = scenario.run(spec)
    assert run.leader_index is None
    final = run.positions[-1]
    radius = np.hypot(*(final - final.mean(axis=0)).T).max()
    assert radius < SWARM_RADIUS_MAX_M
    assert metrics.closest_pair_distance(final) > CLOSEST_PAIR_MIN_M
