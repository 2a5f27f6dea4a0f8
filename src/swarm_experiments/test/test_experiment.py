"""The experiment runner as a user runs it: run folders, every process stopped, Ctrl-C."""

import contextlib
import io
import json
import os
import pathlib
import signal
import socket
import subprocess

from ament_index_python.packages import get_package_prefix
import pytest
from swarm_experiments.bag import topic_counts
from swarm_experiments.errors import ExperimentError
from swarm_experiments.experiment import run_sites
from swarm_experiments.sites import experiment_sites
from swarm_experiments.supervisor import tail
from swarm_testing.waiting import wait_for

pytestmark = pytest.mark.integration

REPO = pathlib.Path(__file__).resolve().parents[3]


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


@contextlib.contextmanager
def no_leftovers(run_dir):
    """On the way out, kill what is still running for ``run_dir`` (a test that failed midway)."""
    try:
        yield
    finally:
        for pid in processes_of(run_dir):
            with contextlib.suppress(ProcessLookupError):
                os.kill(pid, signal.SIGKILL)


def domain_base(ros_domains):
    """Return --domain-base for two leased domains (the sites take base+1 and base+2)."""
    return ros_domains(2).ids[0] - 1


def finished_run(args, run_dir, base):
    """Run ``experiment ARGS`` into ``run_dir``; check it ended well and cleanly; its summary."""
    # The timeout only catches a hang: a 10 s run takes about 40 s here under load.
    with no_leftovers(run_dir):
        result = subprocess.run(
            [experiment_exe(), *args, '--out', str(run_dir), '--no-progress',
             '--domain-base', str(base)],
            capture_output=True, text=True, timeout=300, env=run_env(), cwd=run_dir.parent)
        assert result.returncode == 0, result.stdout + result.stderr
        assert processes_of(run_dir) == []
    return json.loads((run_dir / 'summary.json').read_text())


def test_three_sites_through_a_router_each_receive_both_others(tmp_path, ros_domains):
    run_dir = tmp_path / 'sites3'
    # The duration counts from the nodes' start: the last site links a few seconds in.
    summary = finished_run(['--sites', 'ucla,uc,eth', '--robots-per-site', '2',
                            '--duration', '8'], run_dir, ros_domains(3).ids[0] - 1)
    sites = ('ucla', 'uc', 'eth')
    assert sorted(summary['delay']) == sorted(f'{a}->{b}' for a in sites for b in sites
                                              if a != b)
    for direction, entry in summary['delay'].items():
        # Reliable, congestion control BLOCK: none lost once linked.
        assert entry['received'] > 0 and entry['lost'] == 0, (direction, entry)
    for site in sites:
        # One topic per peer in each site's bag, both peers there (the recorders find the
        # topics a few seconds into a short run: few messages, maybe none yet).
        topics = topic_counts(run_dir / 'bags' / site)
        assert {f'/{site}/remote/{peer}/states' for peer in set(sites) - {site}} <= set(topics)
        assert summary['messages_in_bags'][site]['remote_states_by_site'].keys() <= \
            set(sites) - {site}
    assert 'listening on' in (run_dir / 'logs' / 'router.log').read_text()


def test_experiment_1_with_the_tracker_leaves_a_complete_run_folder(tmp_path, ros_domains):
    run_dir = tmp_path / 'exp1'
    summary = finished_run(['1', '--duration', '10', '--ucla-testbed', 'tracked'], run_dir,
                           domain_base(ros_domains))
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


def test_experiment_3_drives_fake_robots_through_the_real_drivers(tmp_path, ros_domains):
    run_dir = tmp_path / 'exp3'
    summary = finished_run(['3', '--duration', '10', '--uc-testbed', 'khepera3'], run_dir,
                           domain_base(ros_domains))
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
    # No fixes relayed to the fake cars (plan.states_source says why).
    assert 'GPS relay' not in (run_dir / 'logs' / 'ucla_driver.log').read_text()
    # The fakes simulate the robots' bodies: their contact reports are in both bags.
    assert sorted(summary['contacts']) == ['uc', 'ucla']
    # Issue 12's claims that hold over the whole of a short run (the following needs a
    # minute: bench/RESULTS.md): no body touched another, every body stayed inside its
    # arena.
    for site in ('ucla', 'uc'):
        assert summary['contacts'][site]['contacts'] == '0', summary['contacts'][site]
        assert summary['clearance'][site]['contacts'] == 0, summary['clearance'][site]
        assert summary['arena'][site]['inside_all_the_time'], summary['arena'][site]
    assert summary['following']['leader_speed_mps'] is not None, summary['following']


def test_ctrl_c_stops_every_node_and_keeps_the_recording(tmp_path, ros_domains):
    run_dir = tmp_path / 'interrupted'
    with no_leftovers(run_dir):
        runner = subprocess.Popen(
            [experiment_exe(), '2', '--duration', '120', '--out', str(run_dir), '--no-progress',
             '--domain-base', str(domain_base(ros_domains))],
            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=run_env(),
            cwd=tmp_path)
        try:
            csv_path = run_dir / 'links' / 'link_uc_from_ucla.csv'

            def delivered():
                assert runner.poll() is None, runner.stdout.read()
                return csv_path.exists() and len(csv_path.read_text().splitlines()) > 20
            wait_for(delivered, 60.0, 'the bridge to deliver 20 matrices')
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


@pytest.mark.root('experiment netem: network namespaces, /dev/net/tun')
def test_netem_puts_the_configured_delay_between_the_sites(tmp_path, ros_domains):
    before = set(subprocess.run(['ip', 'netns', 'list'], capture_output=True, text=True,
                                check=True).stdout.split())
    run_dir = tmp_path / 'netem'
    summary = finished_run(['netem', '--duration', '12', '--delay-ms', '40', '--jitter-ms', '2',
                            '--loss-percent', '0'], run_dir, domain_base(ros_domains))
    for direction in ('ucla->uc', 'uc->ucla'):
        delay = summary['delay'][direction]
        assert delay['received'] > 20
        # 40 ms +- 2 ms one way; the bridge's clock-offset correction leaves the one-way
        # figure, and CPU load only adds.
        assert 0.036 < delay['p50_s'] < 0.2, delay
    assert summary['relay']['a_to_b']['forwarded'] > 0
    # Kept beside the bags for analyze, and shown on the report page.
    assert json.loads((run_dir / 'relay.json').read_text()) == summary['relay']
    assert 'relay direction' in (run_dir / 'report.html').read_text()
    after = set(subprocess.run(['ip', 'netns', 'list'], capture_output=True, text=True,
                               check=True).stdout.split())
    assert not {ns for ns in after - before if ns.startswith('swx')}, 'namespaces left behind'


def test_a_site_that_fails_to_come_up_names_the_node_its_status_and_its_last_lines(
        tmp_path, ros_domains):
    """Issue 18 item 3: UC's bridge cannot listen (its port is taken) and dies at start-up."""
    run_dir = tmp_path / 'failed'
    with no_leftovers(run_dir):
        with socket.create_server(('127.0.0.1', 0)) as taken:
            port = taken.getsockname()[1]
            sites = experiment_sites('2', domain_base(ros_domains), port)
            with pytest.raises(ExperimentError) as caught:
                run_sites(sites, run_dir, 30.0, experiment='2', progress=False,
                          stream=io.StringIO())
        log = run_dir / 'logs' / 'uc_bridge.log'
        last = tail(log, 20)
        assert str(port) in '\n'.join(last), 'the bridge died of something else'
        lines = str(caught.value).splitlines()
        which = 'last line' if len(last) == 1 else f'last {len(last)} lines'
        assert lines[0] == \
            f'not every site came up: uc/bridge exited with status 1; {which} of {log}:'
        assert lines[1:len(last) + 1] == [f'    {line}' for line in last]
        assert processes_of(run_dir) == []
        # The folder still tells what happened: the error in run.json and on the report page.
        assert json.loads((run_dir / 'run.json').read_text())['error'] == str(caught.value)
        assert 'the run failed: not every site came up: uc/bridge exited with status 1' in \
            (run_dir / 'report.html').read_text()
