"""The offline ``simulate`` command: outputs, scenario validation, errors."""

import csv

import numpy as np
import pytest
from swarm_control import scenario, simulate
from swarm_control.errors import ScenarioError
import yaml

SMALL = """
duration_s: 3.0
rate_hz: 10.0
seed: 1
leader: {site: ucla, path: circle, center: [1.5, 1.5], radius_m: 1.0, speed_mps: 0.2}
sites: [{name: ucla, robots: 3}, {name: uc, robots: 2}]
start: {region: [1.0, 1.0, 2.0, 2.0], min_separation_m: 0.15}
snapshots_s: [0.0, 1.5, 3.0]
"""


def test_simulate_writes_trajectories_figures_and_summary(tmp_path, capsys):
    spec = tmp_path / 'small.yaml'
    spec.write_text(SMALL)
    out = tmp_path / 'out'
    assert simulate.main([str(spec), '--out', str(out)]) == 0
    data = np.load(out / 'trajectories.npz')
    assert data['positions'].shape == (31, 6, 2)
    assert data['t'][-1] == pytest.approx(3.0)
    assert data['sites'].tolist() == ['ucla'] * 4 + ['uc'] * 2
    assert int(data['leader_index']) == 0
    with open(out / 'trajectories.csv', newline='') as stream:
        rows = list(csv.DictReader(stream))
    assert len(rows) == 31 * 6
    assert rows[0]['leader'] == '1' and rows[1]['leader'] == '0'
    assert float(rows[-1]['x_m']) == pytest.approx(data['positions'][-1, -1, 0], abs=1e-6)
    for png in ('snapshots.png', 'speeds.png'):
        assert (out / png).read_bytes()[:8] == b'\x89PNG\r\n\x1a\n'
    summary = yaml.safe_load((out / 'summary.yaml').read_text())
    assert summary['leader_speed'] == pytest.approx(0.2)
    assert 'closest_pair' in capsys.readouterr().out


def test_simulate_closed_loop_mode(tmp_path, capsys):
    spec = tmp_path / 'loop.yaml'
    spec.write_text(SMALL + 'closed_loop: {delay_s: 0.1, max_speed_mps: 0.25}\n')
    assert simulate.main([str(spec), '--out', str(tmp_path / 'out')]) == 0
    assert 'closed loop, 0.1 s link delay' in capsys.readouterr().out
    data = np.load(tmp_path / 'out' / 'trajectories.npz')
    speeds = np.hypot(*data['velocities'][1:].transpose(2, 0, 1))
    assert speeds.max() <= 0.3 + 1e-9  # followers 0.25, the leader 0.3


def test_the_shipped_experiment_loads():
    import pathlib
    spec = scenario.load_scenario(
        pathlib.Path(__file__).resolve().parents[1] / 'config' / 'experiment2.yaml')
    assert [(s.name, s.robots) for s in spec.sites] == [('ucla', 10), ('uc', 10)]
    assert spec.rate_hz == 20.0 and spec.leader_site == 'ucla'


@pytest.mark.parametrize(('edit', 'match'), [
    ({'sites': []}, 'sites must be a non-empty list'),
    ({'colour': 'red'}, "unknown keys \\['colour'\\]"),
    ({'integrator': 'euler'}, 'integrator must be one of'),
    ({'gains': {'lr': 0}}, 'gains: MorseParams.lr must be > 0'),
    ({'leader': {'site': 'mars'}}, "leader.site 'mars' is not one of the sites"),
    ({'leader': {'path': 'spiral'}}, "unknown path 'spiral'"),
    ({'start': {'region': [0, 0, 0.1, 0.1], 'min_separation_m': 0.15}},
     'could not place 5 robots 0.15 apart .* at most 3 fit'),
    ({'duration_s': -1}, 'duration_s must be finite and > 0'),
])
def test_bad_scenarios_name_the_problem(tmp_path, capsys, edit, match):
    data = {**yaml.safe_load(SMALL), **edit}
    with pytest.raises(ScenarioError, match=match):
        scenario.run(scenario.parse_scenario(data))
    spec = tmp_path / 'bad.yaml'
    spec.write_text(yaml.safe_dump(data))
    assert simulate.main([str(spec), '--out', str(tmp_path / 'out')]) == 1
    assert capsys.readouterr().err.startswith('simulate: ')


def test_missing_and_invalid_files(tmp_path):
    with pytest.raises(ScenarioError, match='cannot read scenario'):
        scenario.load_scenario(tmp_path / 'absent.yaml')
    broken = tmp_path / 'broken.yaml'
    broken.write_text('sites: [unclosed')
    with pytest.raises(ScenarioError, match='not valid YAML'):
        scenario.load_scenario(broken)


def test_usage_errors_exit_2_and_unwritable_outputs_return_1(tmp_path, capsys):
    with pytest.raises(SystemExit) as usage:
        simulate.main(['--out', str(tmp_path / 'out')])
    assert usage.value.code == 2
    assert 'required: scenario' in capsys.readouterr().err
    spec = tmp_path / 'small.yaml'
    spec.write_text(SMALL)
    blocker = tmp_path / 'a_file'
    blocker.write_text('not a directory')
    assert simulate.main([str(spec), '--out', str(blocker / 'out')]) == 1
    error = capsys.readouterr().err
    assert error.startswith('simulate: cannot write ') and 'a_file' in error


def test_a_start_that_is_not_a_mapping_is_refused():
    with pytest.raises(ScenarioError, match='start must be a mapping'):
        scenario.parse_scenario({**yaml.safe_load(SMALL), 'start': [1, 2]})


def test_random_starts_give_up_after_their_tries_when_the_region_is_nearly_full():
    # Six disks' worth of room (the quick bound passes), but only four points fit 0.15 apart
    # in a 0.2 m square: the draws run out.
    with pytest.raises(ScenarioError, match='could not place 5 robots 0.15 apart'):
        scenario.random_starts(np.random.default_rng(0), 5, (0.0, 0.0, 0.2, 0.2), 0.15,
                               max_tries=2000)


def test_random_starts_keep_their_separation():
    rng = np.random.default_rng(0)
    points = scenario.random_starts(rng, 30, (0.0, 0.0, 2.0, 2.0), 0.2,
                                    avoid=np.array([[1.0, 1.0]]))
    assert points.shape == (30, 2)
    every = np.vstack((points, [[1.0, 1.0]]))
    distances = np.hypot(*(every[:, None] - every[None, :]).transpose(2, 0, 1))
    assert distances[~np.eye(31, dtype=bool)].min() >= 0.2
