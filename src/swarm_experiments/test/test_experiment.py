"""The experiment runner as a user runs it: run folders, every process stopped, Ctrl-C."""

import json
import os
import pathlib
import signal
import subprocess
import time

from ament_index_python.packages import get_package_prefix
import pytest
from swarm_experiments.bag import topic_counts
from swarm_testing.ros import test_domain_id

pytestmark = pytest.mark.integration

REPO = pathlib.Path(__file__).resolve().parents[3]
DOMAIN_BASE_OFFSET = 10  # sites on base+11, base+12


def experiment_exe():
    return str(pathlib.Path(get_package_prefix('swarm_experiments')) / 'lib' /
               'swarm_experiments' / 'experiment')


def run_env():
    return dict(os.environ, SWARMNET_ROOT=str(REPO))


def processes_of(run_dir):
    """Pids of live processes started for ``run_dir`` (their ROS_LOG_DIR is inside it)."""
    marker = f'ROS_LOG_DIR={run_dir}'.encode()
    pids = []
    for entry in pathlib.Path('/proc').iterdir():
        if not entry.name.isdigit():
            continue
        try:
            if marker in (entry / 'environ').read_bytes() and \
                    (entry / 'stat').read_text().split()[2] != 'Z':
                pids.append(int(entry.name))
        except OSError:
            continue
    return pids


def run_experiment(args, run_dir, timeout_s):
    return subprocess.run(
        [experiment_exe(), *args, '--out', str(run_dir), '--no-progress',
         '--domain-base', str(test_domain_id(DOMAIN_BASE_OFFSET))],
        capture_output=True, text=True, timeout=timeout_s, env=run_env(), cwd=run_dir.parent)


def test_experiment_1_with_the_tracker_leaves_a_complete_run_folder(tmp_path):
    run_dir = tmp_path / 'exp1'
    result = run_experiment(['1', '--duration', '10', '--ucla-testbed', 'tracked'], run_dir, 90)
    assert result.returncode == 0, result.stdout + result.stderr
    assert processes_of(run_dir) == []
    summary = json.loads((run_dir / 'summary.json').read_text())
    assert summary['sites'] == ['ucla']
    assert summary['delay'] == {}
    # The tracker sees the 11 robots (one may be lost for a moment when tags come close).
    assert summary['settled']['robots'] >= 9, summary['settled']
    assert summary['experiment']['experiment'] == '1'
    assert set(summary['figures']) == {'figures/snapshots.png', 'figures/speeds.png'}
    counts = topic_counts(run_dir / 'bags' / 'ucla')
    assert counts['/ucla/ground_truth'][1] > 50  # fleet_sim's true poses, rendered
    assert counts['/ucla/states'][1] > 30  # the tracker's estimates
    assert counts['/ucla/commands'][1] > 50
    assert counts['/ucla/leader/path'][1] == 1
    assert 'calibrated' in (run_dir / 'logs' / 'ucla_tracker.log').read_text()


def test_experiment_3_drives_fake_robots_through_the_real_drivers(tmp_path):
    run_dir = tmp_path / 'exp3'
    result = run_experiment(['3', '--duration', '10', '--uc-testbed', 'khepera3'], run_dir, 90)
    assert result.returncode == 0, result.stdout + result.stderr
    assert processes_of(run_dir) == []
    summary = json.loads((run_dir / 'summary.json').read_text())
    assert summary['robots_per_site'] == {'ucla': 11, 'uc': 10}
    assert summary['delay']['ucla->uc']['received'] > 20
    assert summary['delay']['uc->ucla']['received'] > 20
    # Both sites' states came from their drivers (the robots' own reports).
    for site, driver in (('ucla', 'microcar'), ('uc', 'khepera3')):
        assert topic_counts(run_dir / 'bags' / site)[f'/{site}/driver/status'][1] >= 3
        assert f'driver {driver} for site {site}' in \
            (run_dir / 'logs' / f'{site}_driver.log').read_text()
    processes = json.loads((run_dir / 'run.json').read_text())['processes']
    assert not [p for p in processes['ucla'] + processes['uc'] if 'fleet_sim' in p]


def test_ctrl_c_stops_every_node_and_keeps_the_recording(tmp_path):
    run_dir = tmp_path / 'interrupted'
    runner = subprocess.Popen(
        [experiment_exe(), '2', '--duration', '120', '--out', str(run_dir), '--no-progress',
         '--domain-base', str(test_domain_id(DOMAIN_BASE_OFFSET))],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=run_env(),
        cwd=tmp_path)
    try:
        csv_path = run_dir / 'links' / 'link_uc_from_ucla.csv'
        deadline = time.monotonic() + 40
        while not (csv_path.exists() and len(csv_path.read_text().splitlines()) > 20):
            assert runner.poll() is None, runner.stdout.read()
            assert time.monotonic() < deadline, 'the bridge never delivered'
            time.sleep(0.1)
        assert len(processes_of(run_dir)) >= 8
        runner.send_signal(signal.SIGINT)
        output, _ = runner.communicate(timeout=60)
    finally:
        if runner.poll() is None:
            runner.kill()
            runner.wait(timeout=10)
    assert runner.returncode == 130, output
    assert 'interrupted; every node stopped' in output
    assert processes_of(run_dir) == []
    for site in ('ucla', 'uc'):
        assert (run_dir / 'bags' / site / 'metadata.yaml').exists(), f'{site} bag not closed'
    summary = json.loads((run_dir / 'summary.json').read_text())
    # At least what had arrived when Ctrl-C came (20 rows), every one of them analysed.
    assert summary['delay']['ucla->uc']['received'] >= 20


def test_netem_puts_the_configured_delay_between_the_sites(tmp_path):
    if os.geteuid() != 0:
        pytest.fail('experiment netem needs root (network namespaces, /dev/net/tun); '
                    f'running as uid {os.geteuid()}')
    before = set(subprocess.run(['ip', 'netns', 'list'], capture_output=True, text=True,
                                check=True).stdout.split())
    run_dir = tmp_path / 'netem'
    result = run_experiment(['netem', '--duration', '12', '--delay-ms', '40',
                             '--jitter-ms', '2', '--loss-percent', '0'], run_dir, 90)
    assert result.returncode == 0, result.stdout + result.stderr
    assert processes_of(run_dir) == []
    summary = json.loads((run_dir / 'summary.json').read_text())
    for direction in ('ucla->uc', 'uc->ucla'):
        delay = summary['delay'][direction]
        assert delay['received'] > 20
        # 40 ms +- 2 ms one way; the bridge's clock-offset correction leaves the one-way
        # figure, and CPU load only adds.
        assert 0.036 < delay['p50_s'] < 0.2, delay
    assert summary['relay']['a_to_b']['forwarded'] > 0
    after = set(subprocess.run(['ip', 'netns', 'list'], capture_output=True, text=True,
                               check=True).stdout.split())
    assert not {ns for ns in after - before if ns.startswith('swx')}, 'namespaces left behind'
