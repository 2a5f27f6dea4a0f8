"""Site plans (plan.py) and scripts/site.sh, which runs them: steps, errors, Ctrl-C, ros2 run.

(Over 400 lines: the plans and the script that prints and runs them, tested together as a
user meets them.)
"""

import dataclasses
import os
import pathlib
import shlex
import signal
import subprocess

import numpy as np
import pytest
from swarm_experiments.errors import PlanError
from swarm_experiments.experiment import with_gains
from swarm_experiments.installation import Installation
from swarm_experiments.plan import router_step, site_plan
from swarm_experiments.sites import experiment_sites, robot_ids, router_sites, SITE_PRESETS
from swarm_testing.waiting import wait_for

REPO = pathlib.Path(__file__).resolve().parents[3]
SCRIPT = REPO / 'scripts' / 'site.sh'


def plan_of(tmp_path, site):
    return {step.name: step for step in site_plan(site, tmp_path).steps}


def site_script(*args, env=None, timeout=60):
    """Run scripts/site.sh with ``args``; return the completed process (text)."""
    return subprocess.run(['bash', str(SCRIPT), *args], capture_output=True, text=True,
                          timeout=timeout, env=dict(os.environ, **(env or {})))


def running(pid):
    """Whether ``pid`` is a live process (a zombie has exited)."""
    try:
        return pathlib.Path(f'/proc/{pid}/stat').read_text().split()[2] != 'Z'
    except FileNotFoundError:
        return False


def printed_steps(text):
    """Parse ``--print`` output: (kind, name, env, argv) per line."""
    steps = []
    for line in text.splitlines():
        kind, name, command = line.split('\t', 2)
        words = shlex.split(command)
        env = {}
        if words[0] == 'env':
            words.pop(0)
            while '=' in words[0] and not words[0].startswith('-'):
                key, value = words.pop(0).split('=', 1)
                env[key] = value
        steps.append((kind, name, env, tuple(words)))
    return steps


def test_ucla_plan_runs_every_node_in_its_namespace_with_its_config(tmp_path):
    (uc, ucla) = experiment_sites('2', 40, 7447)
    steps = plan_of(tmp_path, ucla)
    assert list(steps) == ['ucla/recorder', 'ucla/fleet_sim', 'ucla/controller', 'ucla/leader',
                           'ucla/make_certs', 'ucla/bridge']
    for name, step in steps.items():
        if step.kind == 'node':
            assert step.env == {'ROS_DOMAIN_ID': '41', 'ROS_LOG_DIR': f'{tmp_path}/logs/ros'}
            assert step.argv[0].endswith(name.split('/')[1]) or step.argv[:2] == ('ros2', 'run')
            assert '--ros-args -r __ns:=/ucla' in ' '.join(step.argv)
    assert steps['ucla/make_certs'].kind == 'once'
    assert steps['ucla/make_certs'].argv[-2:] == ('ucla', 'uc')
    controller = ' '.join(steps['ucla/controller'].argv)
    assert 'share/swarm_control/config/controller.yaml' in controller
    assert '-p site:=ucla' in controller
    fleet = steps['ucla/fleet_sim'].argv
    assert 'robot_ids:=[0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10]' in fleet
    assert {'leader_id:=0', 'seed:=1'} <= set(fleet)
    bridge = steps['ucla/bridge'].argv
    assert "peers:=['uc@127.0.0.1:7447']" in bridge
    assert 'role:=client' in bridge
    assert f'log_dir:={tmp_path}/links' in bridge
    assert f'tls.key:={tmp_path}/certs/ucla.key' in bridge
    assert f'bag_path:={tmp_path}/bags/ucla' in steps['ucla/recorder'].argv


def test_uc_plan_listens_and_has_no_leader(tmp_path):
    (uc, _) = experiment_sites('2', 40, 7447)
    steps = plan_of(tmp_path, uc)
    assert 'uc/leader' not in steps
    bridge = steps['uc/bridge'].argv
    assert {'role:=server', 'listen_host:=127.0.0.1', 'listen_port:=7447',
            "peers:=['ucla']"} <= set(bridge)
    assert 'share/swarm_bridge/config/bridge_server.yaml' in ' '.join(bridge)
    fleet = steps['uc/fleet_sim'].argv
    assert 'robot_ids:=[101, 102, 103, 104, 105, 106, 107, 108, 109, 110]' in fleet
    assert {'leader_id:=-1', 'seed:=2'} <= set(fleet)


def test_certificates_are_made_only_when_the_folder_has_no_ca(tmp_path):
    (uc, _) = experiment_sites('2', 40, 7447)
    (tmp_path / 'certs').mkdir()
    (tmp_path / 'certs' / 'ca.pem').write_text('')
    assert 'uc/make_certs' not in plan_of(tmp_path, uc)


def test_microcar_testbed_runs_the_driver_against_fake_cars(tmp_path):
    ucla = experiment_sites('3', 40, 7447)[1]
    steps = plan_of(tmp_path, ucla)
    assert 'ucla/fleet_sim' not in steps
    cars = steps['ucla/fake_microcar']
    # In the site's ROS domain: the fake publishes its cars' body contacts there.
    assert cars.kind == 'node' and cars.env['ROS_DOMAIN_ID'] == steps['ucla/driver'].env[
        'ROS_DOMAIN_ID']
    assert cars.argv[cars.argv.index('--robots') + 1] == '0,1,2,3,4,5,6,7,8,9,10'
    poses = cars.argv[cars.argv.index('--poses') + 1].split(';')
    # 0.3 m apart in the swarm frame, centred on UCLA's floor (1.5 x 2.0 m less 0.1 m a side
    # holds the 1.5 m area: 0.26 m apart there).
    assert poses[:2] == ['0.295,0.675,0', '0.555,0.675,0'] and poses[4] == '0.295,0.935,0'
    assert len(poses) == 11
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
    initial = next(a for a in driver if a.startswith('initial_poses:='))
    # UC's 2 x 2 m floor (less 0.1 m a side) plays the 1.5 m swarm area: 0.36 m apart there.
    assert initial.startswith('initial_poses:=[0.550, 0.730, 0.000, 0.910, 0.730, 0.000,')
    # Its start grid is offset from the micro-cars' so the two sites never coincide.
    ucla = plan_of(tmp_path, experiment_sites('3', 40, 7447)[1])['ucla/fake_microcar'].argv
    assert player[player.index('--poses') + 1].split(';')[0] != \
        ucla[ucla.index('--poses') + 1].split(';')[0]


def test_each_site_plays_the_swarm_area_on_its_own_arena(tmp_path):
    uc, ucla = experiment_sites('3', 40, 7447, uc_testbed='khepera3')
    assert (ucla.arena, uc.arena) == ((1.5, 2.0), (2.0, 2.0))
    # Each floor less 0.1 m a side holds the 1.5 x 1.5 m swarm area, centred.
    np.testing.assert_allclose(ucla.frame_map.positions([[0.1, 0.35], [1.4, 1.65]]),
                               [[0.0, 0.0], [1.5, 1.5]], atol=1e-12)
    np.testing.assert_allclose(uc.frame_map.positions([[0.1, 0.1], [1.9, 1.9]]),
                               [[0.0, 0.0], [1.5, 1.5]], atol=1e-12)
    maps = (f"site_frame_maps:=['ucla={ucla.frame_map.text()}', "
            f"'uc={uc.frame_map.text()}']")
    steps = plan_of(tmp_path, ucla)
    controller = steps['ucla/controller'].argv
    assert {maps, 'arena_max:=[1.5, 2.0]', 'length_scale_m:=0.05'} <= set(controller)
    assert 'arena_max:=[1.5, 2.0]' in steps['ucla/safety_filter'].argv
    # The leader circles the swarm area's centre, in UCLA's own frame (0.35 m at 0.1 m/s in
    # the swarm frame).
    assert {'path:=circle', 'center:=[0.75, 1.0]', 'radius_m:=0.303333',
            'speed_mps:=0.086667'} <= set(steps['ucla/leader'].argv)
    uc_steps = plan_of(tmp_path, uc)
    assert 'arena_max:=[2.0, 2.0]' in uc_steps['uc/controller'].argv
    assert 'arena_max:=[2.0, 2.0]' in uc_steps['uc/safety_filter'].argv
    # A virtual site plays the area at scale 1; the paper's experiment keeps its 3 x 3 m.
    virtual_uc, virtual_ucla = experiment_sites('2', 40, 7447)
    assert virtual_ucla.arena == (3.0, 3.0) and virtual_ucla.frame_maps == ()
    paper = plan_of(tmp_path, virtual_ucla)
    assert 'arena_max:=[3.0, 3.0]' in paper['ucla/fleet_sim'].argv
    assert not any(a.startswith(('path:=', 'center:=')) for a in paper['ucla/leader'].argv)
    mixed_uc, mixed_ucla = experiment_sites('2', 40, 7447, uc_testbed='khepera3')
    assert mixed_ucla.arena == (1.5, 1.5) and mixed_ucla.frame_map.is_identity
    assert mixed_uc.frame_map.scale == pytest.approx(1.5 / 1.8)


def test_per_site_gains_reach_that_sites_controller_only(tmp_path):
    uc, ucla = experiment_sites('3', 40, 7447, uc_testbed='khepera3')
    ucla = dataclasses.replace(ucla, gains=('Cl=0.01', 'C0=0.02'))
    ucla_argv = plan_of(tmp_path, ucla)['ucla/controller'].argv
    assert {'Cl:=0.01', 'C0:=0.02', 'Cr:=30.0'} <= set(ucla_argv)
    # The site's own gains replace the swarm area's (testbeds: Cr 30, C0 0.05, Cl 0.02).
    assert [a for a in ucla_argv if a.startswith(('Cl:=', 'C0:='))] == ['C0:=0.02', 'Cl:=0.01']
    uc_argv = plan_of(tmp_path, uc)['uc/controller'].argv
    assert {'Cr:=30.0', 'C0:=0.05', 'Cl:=0.02'} <= set(uc_argv)
    for bad in (('Cx=1',), ('Cl=x',), ('Cl',)):
        with pytest.raises(PlanError, match='must be NAME=NUMBER'):
            plan_of(tmp_path, dataclasses.replace(ucla, gains=bad))
    with pytest.raises(PlanError, match='swarm area must be one of'):
        plan_of(tmp_path, dataclasses.replace(ucla, swarm_area='moon'))


def test_the_runner_gives_each_site_its_gains():
    sites = with_gains(experiment_sites('3', 40, 7447), ['ucla:Cl=0.02', 'ucla:C0=0.05'])
    assert [site.gains for site in sites] == [(), ('Cl=0.02', 'C0=0.05')]
    for bad in ('Cl=0.02', 'mars:Cl=0.02'):
        with pytest.raises(PlanError, match='must be SITE:NAME=VALUE'):
            with_gains(sites, [bad])


def test_robot_testbeds_pass_the_safety_filter_and_kheperas_track_their_points(tmp_path):
    uc, ucla = experiment_sites('3', 40, 7447, uc_testbed='khepera3')
    uc_steps, ucla_steps = plan_of(tmp_path, uc), plan_of(tmp_path, ucla)
    assert {'tracking_point_m:=0.05', 'allow_reverse:=true'} <= set(uc_steps['uc/driver'].argv)
    assert {'control_point_m:=0.05', 'site_control_points:=[ucla=0.0]'} <= set(
        uc_steps['uc/controller'].argv)
    # The micro-cars keep the heading law; UCLA's controller places UC's robots at 5 cm.
    assert 'tracking_point_m:=0.05' not in ucla_steps['ucla/driver'].argv
    assert {'control_point_m:=0.0', 'site_control_points:=[uc=0.05]'} <= set(
        ucla_steps['ucla/controller'].argv)
    # Robot bodies: the safety filter sits between the controller and leader and the driver.
    for name, steps in (('uc', uc_steps), ('ucla', ucla_steps)):
        safety = steps[f'{name}/safety_filter'].argv
        assert f"robot_type:={'khepera3' if name == 'uc' else 'microcar'}" in safety
        for node in ('controller', 'leader') if name == 'ucla' else ('controller',):
            argv = steps[f'{name}/{node}'].argv
            assert argv[argv.index('commands:=commands_desired') - 1] == '-r'
        assert 'commands:=commands_desired' not in steps[f'{name}/driver'].argv
    assert 'control_point_m:=0.05' in uc_steps['uc/safety_filter'].argv
    # The controllers remember what the filters sent; micro-cars may back up (as Kheperas).
    for name, steps in (('uc', uc_steps), ('ucla', ucla_steps)):
        controller = steps[f'{name}/controller'].argv
        assert 'filtered_commands:=true' in controller
        assert controller[controller.index('filtered_commands:=commands') - 1] == '-r'
        assert 'allow_reverse:=true' in steps[f'{name}/safety_filter'].argv
        assert 'allow_reverse:=true' in steps[f'{name}/driver'].argv
    # The fakes watch their robots' bodies and publish the contacts in the site's domain.
    for name, steps, fake in (('uc', uc_steps, 'fake_player'),
                              ('ucla', ucla_steps, 'fake_microcar')):
        step = steps[f'{name}/{fake}']
        assert step.argv[step.argv.index('--contacts-site') + 1] == name
        assert step.env['ROS_DOMAIN_ID'] == str(steps[f'{name}/driver'].env['ROS_DOMAIN_ID'])
    # Alike sites need no per-site entry.
    uc2, _ = experiment_sites('2', 40, 7447)
    controller = plan_of(tmp_path, uc2)['uc/controller'].argv
    assert not any(arg.startswith('site_control_points:=') for arg in controller)
    # fleet_sim's virtual robots run without the filter (they reproduce the paper's swarm).
    assert 'uc/safety_filter' not in plan_of(tmp_path, uc2)
    assert 'commands:=commands_desired' not in controller


def test_tracked_testbed_puts_the_tracker_between_fleet_sim_and_the_controller(tmp_path):
    ucla = experiment_sites('2', 40, 7447, ucla_testbed='tracked')[1]
    plan = site_plan(ucla, tmp_path)
    steps = {step.name: step for step in plan.steps}
    assert 'publish_topic_mode:=ground_truth' in steps['ucla/fleet_sim'].argv
    tracker = steps['ucla/tracker'].argv
    arena = pathlib.Path(next(a for a in tracker if a.startswith('arena_file:='))[12:])
    assert {'camera.top.source:=synthetic', 'leader_id:=0'} <= set(tracker)
    assert not arena.exists(), 'planning writes nothing'
    plan.prepare()
    text = arena.read_text()
    assert text == plan.files[arena]
    assert 'size_m: [3.0, 3.0]' in text
    assert [f'  - {{id: {k}}}' in text for k in range(11)] == [True] * 11
    assert (tmp_path / 'logs' / 'ros').is_dir() and (tmp_path / 'links').is_dir()


@pytest.mark.parametrize('changes, message', [
    ({'role': 'boss'}, "role must be server, client or none (got 'boss')"),
    ({'domain': 400}, 'domain must be 0..232 (got 400)'),
    ({'robots': '1-x'}, "bad robot ids '1-x'"),
    ({'robots': ''}, 'robots are required'),
    ({'testbed': 'hovercraft'}, 'testbed must be virtual, tracked, microcar or khepera3'),
    ({'listen': 'nowhere'}, "listen must be HOST:PORT (got 'nowhere')"),
    ({'name': 'UCLA'}, "bad site name 'UCLA'"),
    ({'peer_testbeds': ('uc:khepera3',)}, "peer testbed 'uc:khepera3' must be site=testbed"),
    ({'transport': 'pigeon'}, "transport must be tls or zenoh (got 'pigeon')"),
    ({'transport': 'zenoh'}, "transport zenoh needs the router's endpoint"),
    ({'transport': 'zenoh', 'router': 'tls/127.0.0.1:7447'}, 'peers are site names'),
    ({'peers': ('uc', 'uc')}, 'peers must be other sites, each once')])
def test_bad_site_settings_are_named(tmp_path, changes, message):
    site = dataclasses.replace(SITE_PRESETS['ucla'], **changes)
    with pytest.raises(PlanError) as caught:
        site_plan(site, tmp_path)
    assert message in str(caught.value)


def test_sites_through_a_router_are_zenoh_clients_each_listing_every_other(tmp_path):
    sites = router_sites(['ucla', 'uc', 'eth'], 40, 'tls/127.0.0.1:7447', robots=2)
    assert [(s.name, s.domain, s.robots, s.leader, s.peers) for s in sites] == [
        ('ucla', 41, '1-2', 0, ('uc', 'eth')), ('uc', 42, '101-102', None, ('ucla', 'eth')),
        ('eth', 43, '201-202', None, ('ucla', 'uc'))]
    plans = [plan_of(tmp_path, site) for site in sites]
    eth = plans[2]
    bridge = eth['eth/bridge'].argv
    assert {'transport:=zenoh', 'zenoh.mode:=client', "zenoh.connect:=['tls/127.0.0.1:7447']",
            "peers:=['ucla', 'uc']"} <= set(bridge)
    assert 'share/swarm_bridge/config/bridge_zenoh.yaml' in ' '.join(bridge)
    assert not any(arg.startswith('role:=') for arg in bridge)
    for name in ('eth/controller', 'eth/recorder'):
        assert 'peer_sites:=[ucla, uc]' in eth[name].argv
    # One CA for every site and the router: the same make_certs at each site, run once.
    made = {plan[f'{site.name}/make_certs'].argv for plan, site in zip(plans, sites)}
    assert len(made) == 1
    assert made.pop()[-6:] == ('--out', f'{tmp_path}/certs', 'ucla', 'uc', 'eth', 'router')
    router = router_step(sites, tmp_path)
    assert router.argv[-12:] == (
        '--listen', 'tls/127.0.0.1:7447', '--ca', f'{tmp_path}/certs/ca.pem', '--cert',
        f'{tmp_path}/certs/router.pem', '--key', f'{tmp_path}/certs/router.key', '--sites',
        'ucla', 'uc', 'eth')


def test_site_script_runs_a_zenoh_site_and_its_router(tmp_path):
    result = site_script('eth', '--domain', '43', '--robots', '201-202', '--transport', 'zenoh',
                         '--router', 'tls/127.0.0.1:7447', '--peers', 'ucla,uc',
                         '--start-router', '--run-dir', str(tmp_path), '--print')
    assert result.returncode == 0, result.stderr
    steps = {name: argv for _, name, _, argv in printed_steps(result.stdout)}
    assert "zenoh.connect:=['tls/127.0.0.1:7447']" in steps['eth/bridge']
    assert list(steps)[-1] == 'router'
    assert steps['router'][-4:] == ('--sites', 'eth', 'ucla', 'uc')


def test_sites_through_a_router_refuse_bad_requests():
    with pytest.raises(PlanError, match='two sites or more'):
        router_sites(['ucla'], 40, 'tls/127.0.0.1:7447')
    with pytest.raises(PlanError, match='lists a site twice'):
        router_sites(['ucla', 'uc', 'ucla'], 40, 'tls/127.0.0.1:7447')
    with pytest.raises(PlanError, match="'router' names the router, not a site"):
        router_sites(['ucla', 'router'], 40, 'tls/127.0.0.1:7447')
    with pytest.raises(PlanError, match='not all inside 0..232'):
        router_sites(['ucla', 'uc', 'eth'], 230, 'tls/127.0.0.1:7447')
    with pytest.raises(PlanError, match='transport zenoh through one endpoint'):
        router_step(experiment_sites('2', 40, 7447), pathlib.Path('/tmp'))


def test_robot_ids_take_ranges_and_lists():
    assert robot_ids('1-3,7,9-10') == [1, 2, 3, 7, 9, 10]
    with pytest.raises(PlanError, match="bad robot ids '1,,2'"):
        robot_ids('1,,2')


def test_experiment_sites_refuse_bad_requests():
    with pytest.raises(PlanError, match="experiment '4' is not one of"):
        experiment_sites('4', 40, 1)
    with pytest.raises(PlanError, match='outside 0..232'):
        experiment_sites('2', 231, 1)
    with pytest.raises(PlanError, match='two network namespaces'):
        experiment_sites('netem', 40, 1)


def test_site_script_prints_the_plan_of_plan_py(tmp_path):
    result = site_script('uc', '--domain', '42', '--listen', '127.0.0.1:7447',
                         '--run-dir', str(tmp_path), '--print')
    assert result.returncode == 0, result.stderr
    (uc, _) = experiment_sites('2', 40, 7447)
    plan = site_plan(uc, tmp_path)
    assert result.stdout.splitlines() == [step.line() for step in plan.steps]
    assert [(s.kind, s.name, dict(s.env), s.argv) for s in plan.steps] == \
        printed_steps(result.stdout)


@pytest.mark.parametrize('args, status, message', [
    (['--frobnicate'], 2, 'unrecognized arguments: --frobnicate'),
    (['--role', 'boss'], 2, "invalid choice: 'boss'"),
    (['--robots', '1-x'], 1, "site: bad robot ids '1-x'"),
    (['--leader', 'first'], 1, "site: --leader must be an id or none (got 'first')"),
    (['--domain', '400'], 1, 'site: site ucla: domain must be 0..232 (got 400)')])
def test_site_script_refuses_bad_options(tmp_path, args, status, message):
    result = site_script('ucla', '--run-dir', str(tmp_path), *args, '--print')
    assert (result.returncode, result.stdout) == (status, '')
    assert message in result.stderr


def test_a_site_that_is_not_a_preset_needs_domain_and_robots(tmp_path):
    result = site_script('lab', '--run-dir', str(tmp_path), '--print')
    assert result.returncode == 1
    assert "site 'lab' is not a preset (ucla, uc): give --domain and --robots" in result.stderr
    result = site_script('lab', '--domain', '7', '--robots', '1-3', '--run-dir', str(tmp_path),
                         '--print')
    assert result.returncode == 0, result.stderr
    assert [name for _, name, _, _ in printed_steps(result.stdout)] == \
        ['lab/recorder', 'lab/fleet_sim', 'lab/controller']


def test_site_script_stops_every_node_on_ctrl_c(tmp_path, ros_domain):
    script = subprocess.Popen(
        ['bash', str(SCRIPT), 'ucla', '--domain', str(ros_domain), '--role', 'none',
         '--run-dir', str(tmp_path)], stderr=subprocess.PIPE, text=True)
    lines, pids = [], []
    try:
        for line in script.stderr:
            lines.append(line)
            if 'Ctrl-C stops it' in line:
                break
        pids = [int(line.split('(pid ')[1].split(',')[0]) for line in lines if '(pid ' in line]
        assert len(pids) == 4, ''.join(lines)
        recorder_log = tmp_path / 'logs' / 'ucla_recorder.log'
        wait_for(lambda: 'recording /ucla/states' in (
            recorder_log.read_text() if recorder_log.exists() else ''), 60.0,
            'the recorder to record /ucla/states')
        script.send_signal(signal.SIGINT)
        rest = script.communicate(timeout=60)[1]
    finally:
        if script.poll() is None:  # It hung: take its nodes down with it.
            script.kill()
            script.wait(timeout=10)
            for pid in pids:
                if running(pid):
                    os.kill(pid, signal.SIGKILL)
    assert script.returncode == 130, ''.join(lines) + rest
    assert 'site: stopping ucla' in rest
    for pid in pids:
        wait_for(lambda: not running(pid), 10.0, f'node {pid} to be gone with its site')
    assert (tmp_path / 'bags' / 'ucla' / 'metadata.yaml').exists()


def test_a_package_that_is_not_installed_is_named(tmp_path):
    site = experiment_sites('1', 40, 1)[0]
    nowhere = Installation.from_env({'AMENT_PREFIX_PATH': str(tmp_path),
                                     'PATH': os.environ['PATH']})
    with pytest.raises(PlanError, match='package swarm_experiments is not installed'):
        site_plan(site, tmp_path, installation=nowhere)
    empty = tmp_path / 'empty'
    empty.mkdir()
    result = site_script('ucla', '--print', env={'SWARMNET_ROOT': str(REPO),
                                                 'AMENT_PREFIX_PATH': str(empty)})
    assert result.returncode == 1
    assert 'site.sh: package swarm_experiments is not installed' in result.stderr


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
    # Fake micro-cars too: a program that is not a ROS node.
    result = site_script('ucla', '--testbed', 'microcar', '--run-dir', str(tmp_path / 'run'),
                         '--print', env=env)
    assert result.returncode == 0, result.stderr
    # site.sh itself ran through `ros2 run`, and so does every step it printed.
    assert (bin_dir / 'calls.log').read_text().startswith('run swarm_experiments site ucla')
    steps = printed_steps(result.stdout)
    executables = {'recorder': ('swarm_experiments', 'recorder'),
                   'fake_microcar': ('testbed_drivers', 'fake_microcar'),
                   'driver': ('testbed_drivers', 'driver'),
                   'safety_filter': ('swarm_control', 'safety_filter'),
                   'controller': ('swarm_control', 'controller'),
                   'leader': ('swarm_control', 'leader'),
                   'make_certs': ('swarm_bridge', 'make_certs'),
                   'bridge': ('swarm_bridge', 'bridge')}
    assert sorted(name.split('/')[1] for _, name, _, _ in steps) == sorted(executables)
    for _, name, _, argv in steps:
        package, executable = executables[name.split('/')[1]]
        assert argv[:4] == ('ros2', 'run', package, executable), name
    bridge = next(argv for _, name, _, argv in steps if name == 'ucla/bridge')
    assert 'share/swarm_bridge/config/bridge_client.yaml' in ' '.join(bridge)
    # The argv runs as given: make the site's certificates through the ros2 CLI.
    make_certs = next(argv for _, name, _, argv in steps if name == 'ucla/make_certs')
    subprocess.run(make_certs, env=dict(os.environ, **env), check=True, timeout=60,
                   capture_output=True)
    assert (tmp_path / 'run' / 'certs' / 'ucla.pem').is_file()
    assert 'run swarm_bridge make_certs' in (bin_dir / 'calls.log').read_text()
