"""scripts/site.sh: the plan it prints (what the runner starts), its errors, and Ctrl-C."""

import os
import pathlib
import signal
import subprocess
import time

import pytest
from swarm_experiments.plan import (experiment_sites, find_site_script, parse_plan, PlanError,
                                    site_plan, SiteConfig)
from swarm_testing.ros import test_domain_id

HERE = pathlib.Path(__file__).resolve().parent
SCRIPT = find_site_script(HERE)


def plan_of(tmp_path, site):
    return {step.name: step for step in site_plan(SCRIPT, site, tmp_path, tmp_path / 'certs')}


def test_ucla_plan_runs_every_node_in_its_namespace_with_its_config(tmp_path):
    (uc, ucla) = experiment_sites('2', 40, 7447)
    steps = plan_of(tmp_path, ucla)
    assert list(steps) == ['ucla/recorder', 'ucla/fleet_sim', 'ucla/controller', 'ucla/leader',
                           'ucla/make_certs', 'ucla/bridge']
    for name, step in steps.items():
        if step.kind == 'node':
            assert step.env == {'ROS_DOMAIN_ID': '41', 'ROS_LOG_DIR': f'{tmp_path}/logs/ros'}
            assert step.argv[0].endswith(name.split('/')[1]) or step.argv[:2] == ('ros2', 'run')
            args = ' '.join(step.argv)
            assert '--ros-args -r __ns:=/ucla' in args
    assert steps['ucla/make_certs'].kind == 'once'
    controller = ' '.join(steps['ucla/controller'].argv)
    assert 'share/swarm_control/config/controller.yaml' in controller
    assert '-p site:=ucla' in controller
    fleet = steps['ucla/fleet_sim'].argv
    assert 'robot_ids:=[0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10]' in fleet
    assert 'leader_id:=0' in fleet
    bridge = steps['ucla/bridge'].argv
    assert "peers:=['uc@127.0.0.1:7447']" in bridge
    assert 'role:=client' in bridge
    assert f'log_dir:={tmp_path}/links' in bridge
    assert f'bag_path:={tmp_path}/bags/ucla' in steps['ucla/recorder'].argv


def test_uc_plan_listens_and_has_no_leader(tmp_path):
    (uc, _) = experiment_sites('2', 40, 7447)
    steps = plan_of(tmp_path, uc)
    assert 'uc/leader' not in steps
    bridge = steps['uc/bridge'].argv
    assert {'role:=server', 'listen_host:=127.0.0.1', 'listen_port:=7447',
            "peers:=['ucla']"} <= set(bridge)
    assert 'robot_ids:=[101, 102, 103, 104, 105, 106, 107, 108, 109, 110]' in \
        steps['uc/fleet_sim'].argv


def test_microcar_testbed_runs_the_driver_against_fake_cars(tmp_path):
    ucla = experiment_sites('3', 40, 7447)[1]
    steps = plan_of(tmp_path, ucla)
    assert 'ucla/fleet_sim' not in steps
    cars = steps['ucla/fake_microcar'].argv
    assert cars[cars.index('--robots') + 1] == '0,1,2,3,4,5,6,7,8,9,10'
    assert len(cars[cars.index('--poses') + 1].split(';')) == 11
    driver = steps['ucla/driver'].argv
    assert {'driver:=microcar', 'feedback_states:=true',
            f'port:={tmp_path}/logs/ucla-radio'} <= set(driver)


def test_khepera3_testbed_runs_the_driver_against_fake_player_servers(tmp_path):
    uc = experiment_sites('3', 40, 7447, uc_testbed='khepera3')[0]
    steps = plan_of(tmp_path, uc)
    player = steps['uc/fake_player'].argv
    base = 20000 + 32 * 42
    assert player[player.index('--base-port') + 1] == str(base)
    driver = steps['uc/driver'].argv
    hosts = next(a for a in driver if a.startswith('hosts:='))
    assert hosts.count('127.0.0.1:') == 10 and f"'127.0.0.1:{base + 9}'" in hosts
    assert 'driver:=khepera3' in driver
    # Its start grid is offset from the micro-cars' so the two sites never coincide.
    ucla = plan_of(tmp_path, experiment_sites('3', 40, 7447)[1])['ucla/fake_microcar'].argv
    assert player[player.index('--poses') + 1].split(';')[0] != \
        ucla[ucla.index('--poses') + 1].split(';')[0]


def test_tracked_testbed_puts_the_tracker_between_fleet_sim_and_the_controller(tmp_path):
    ucla = experiment_sites('2', 40, 7447, ucla_testbed='tracked')[1]
    steps = plan_of(tmp_path, ucla)
    assert 'publish_topic_mode:=ground_truth' in steps['ucla/fleet_sim'].argv
    tracker = steps['ucla/tracker'].argv
    arena = pathlib.Path(next(a for a in tracker if a.startswith('arena_file:='))[12:])
    assert {'camera.top.source:=synthetic', 'leader_id:=0'} <= set(tracker)
    text = arena.read_text()
    assert 'size_m: [3.0, 3.0]' in text
    assert [f'  - {{id: {k}}}' in text for k in range(11)] == [True] * 11


@pytest.mark.parametrize('options, message', [
    (['--role', 'boss'], "--role must be server, client or none (got 'boss')"),
    (['--domain', '400'], '--domain must be 0..232'),
    (['--robots', '1-x'], "bad robot ids '1-x'"),
    (['--testbed', 'hovercraft'], '--testbed must be virtual, tracked, microcar or khepera3'),
    (['--frobnicate'], "unknown option '--frobnicate'")])
def test_bad_options_are_named(tmp_path, options, message):
    site = SiteConfig('ucla', 41, 'client', robots='1-3', leader=0, options=tuple(options))
    with pytest.raises(PlanError, match=message.replace('(', r'\(').replace(')', r'\)')):
        site_plan(SCRIPT, site, tmp_path, tmp_path / 'certs')


def test_parse_plan_rejects_malformed_lines():
    with pytest.raises(PlanError, match='line 1 is not kind<TAB>name<TAB>command'):
        parse_plan('node ucla/x /bin/true\n')
    (step,) = parse_plan("node\tucla/x\tenv A=1 B='two words' /bin/echo -p 'x:=[1, 2]'\n")
    assert step.env == {'A': '1', 'B': 'two words'}
    assert step.argv == ('/bin/echo', '-p', 'x:=[1, 2]')
    assert step.process('ns1').argv[:4] == ('ip', 'netns', 'exec', 'ns1')


def test_experiment_sites_refuse_bad_requests():
    with pytest.raises(PlanError, match="experiment '4' is not one of"):
        experiment_sites('4', 40, 1)
    with pytest.raises(PlanError, match='outside 0..232'):
        experiment_sites('2', 231, 1)
    with pytest.raises(PlanError, match='two network namespaces'):
        experiment_sites('netem', 40, 1)


def test_site_script_stops_every_node_on_ctrl_c(tmp_path):
    domain = test_domain_id(7)
    script = subprocess.Popen(
        ['bash', str(SCRIPT), 'ucla', '--domain', str(domain), '--role', 'none',
         '--run-dir', str(tmp_path)], stderr=subprocess.PIPE, text=True)
    lines = []
    try:
        for line in script.stderr:
            lines.append(line)
            if 'Ctrl-C stops it' in line:
                break
        pids = [int(line.split('(pid ')[1].split(',')[0]) for line in lines if '(pid ' in line]
        assert len(pids) == 4, ''.join(lines)
        recorder_log = tmp_path / 'logs' / 'ucla_recorder.log'
        deadline = time.monotonic() + 20
        while 'recording /ucla/states' not in (
                recorder_log.read_text() if recorder_log.exists() else ''):
            assert time.monotonic() < deadline, 'the recorder never started recording'
            time.sleep(0.05)
        script.send_signal(signal.SIGINT)
        rest = script.communicate(timeout=30)[1]
    finally:
        if script.poll() is None:
            script.kill()
    assert script.returncode == 130, ''.join(lines) + rest
    for pid in pids:
        assert not pathlib.Path(f'/proc/{pid}').exists() or \
            (pathlib.Path(f'/proc/{pid}/stat').read_text().split()[2] == 'Z'), pid
    assert (tmp_path / 'bags' / 'ucla' / 'metadata.yaml').exists()


def test_a_package_that_is_not_installed_is_named(tmp_path):
    site = experiment_sites('1', 40, 1)[0]
    with pytest.raises(PlanError, match='package swarm_experiments is not installed'):
        site_plan(SCRIPT, site, tmp_path, tmp_path / 'certs',
                  env={'AMENT_PREFIX_PATH': str(tmp_path)})


# What `ros2 run PKG EXE ARGS...` does on a full ROS 2 install: find the package's prefix on
# AMENT_PREFIX_PATH and run lib/PKG/EXE with ARGS. Also logs each call.
FAKE_ROS2 = r"""#!/usr/bin/env bash
set -euo pipefail
echo "$*" >> "$(dirname "$0")/calls.log"
[ "$1" = run ] || { echo "fake ros2: only 'run' is implemented" >&2; exit 2; }
IFS=':' read -ra prefixes <<< "$AMENT_PREFIX_PATH"
for prefix in "${prefixes[@]}"; do
  if [ -f "$prefix/share/$2/package.xml" ]; then exec "$prefix/lib/$2/$3" "${@:4}"; fi
done
echo "Package '$2' not found" >&2; exit 1
"""


def test_with_a_ros2_cli_every_step_goes_through_ros2_run(tmp_path):
    bin_dir = tmp_path / 'bin'
    bin_dir.mkdir()
    ros2 = bin_dir / 'ros2'
    ros2.write_text(FAKE_ROS2)
    ros2.chmod(0o755)
    env = {'PATH': f'{bin_dir}:{os.environ["PATH"]}'}
    ucla = experiment_sites('3', 40, 7447)[1]  # Fake micro-cars too: a non-ROS program.
    steps = site_plan(SCRIPT, ucla, tmp_path, tmp_path / 'certs', env=env)
    executables = {'recorder': ('swarm_experiments', 'recorder'),
                   'fake_microcar': ('testbed_drivers', 'fake_microcar'),
                   'driver': ('testbed_drivers', 'driver'),
                   'controller': ('swarm_control', 'controller'),
                   'leader': ('swarm_control', 'leader'),
                   'make_certs': ('swarm_bridge', 'make_certs'),
                   'bridge': ('swarm_bridge', 'bridge')}
    assert sorted(step.name.split('/')[1] for step in steps) == sorted(executables)
    for step in steps:
        package, executable = executables[step.name.split('/')[1]]
        assert step.argv[:4] == ('ros2', 'run', package, executable), step
    bridge = next(step for step in steps if step.name == 'ucla/bridge')
    assert 'share/swarm_bridge/config/bridge_client.yaml' in ' '.join(bridge.argv)
    # The argv runs as given: make the site's certificates through the ros2 CLI.
    make_certs = next(step for step in steps if step.name == 'ucla/make_certs')
    subprocess.run(make_certs.argv, env=dict(os.environ, **env), check=True, timeout=60,
                   capture_output=True)
    assert (tmp_path / 'certs' / 'ucla.pem').is_file()
    assert 'run swarm_bridge make_certs' in (bin_dir / 'calls.log').read_text()
