"""Real hardware sources in site plans, site.sh and the runner: options, errors, preflight."""

import dataclasses
import socket

import pytest
from swarm_experiments import bringup, experiment, hardware
from swarm_experiments.errors import PlanError
from swarm_experiments.experiment import build_parser, hardware_sources
from swarm_experiments.plan import site_plan
from swarm_experiments.sites import experiment_sites, SITE_PRESETS
from swarm_msgs_py.kinematics import Pose
from test_site_script import plan_of, printed_steps, site_script
from testbed_drivers.fake_microcar import FakeFirmware, FakeMicrocarServer
from testbed_drivers.fake_player import FakePlayerServer

UCLA_CARS = dataclasses.replace(SITE_PRESETS['ucla'], testbed='microcar', role='none',
                                peers=())
UC_KHEPERAS = dataclasses.replace(SITE_PRESETS['uc'], testbed='khepera3', role='none',
                                  peers=(), robots='101-103')


def params(step):
    return {arg.split(':=', 1)[0]: arg.split(':=', 1)[1] for arg in step.argv if ':=' in arg}


def closed_port():
    with socket.socket() as probe:
        probe.bind(('127.0.0.1', 0))
        return probe.getsockname()[1]


@pytest.fixture
def arena_file(tmp_path):
    path = tmp_path / 'lab-arena.yaml'
    path.write_text('arena: {size_m: [1.5, 2.0], dictionary: apriltag_36h11}\n')
    return str(path)


def test_by_default_the_microcar_site_takes_the_fake_cars_reports_and_relays_nothing(tmp_path):
    steps = plan_of(tmp_path, experiment_sites('3', 40, 7447)[1])
    assert 'ucla/fake_microcar' in steps and 'ucla/tracker' not in steps
    driver = params(steps['ucla/driver'])
    assert (driver['feedback_states'], driver['gps_relay']) == ('true', 'false')
    assert 'relay_feedback' not in driver


def test_the_synthetic_camera_renders_the_robots_reports_and_its_states_are_relayed(
        tmp_path):
    for site in (dataclasses.replace(UCLA_CARS, cameras=('synthetic',)),
                 dataclasses.replace(UC_KHEPERAS, cameras=('synthetic',))):
        steps = plan_of(tmp_path, site)
        assert params(steps[f'{site.name}/tracker'])['camera.top.source'] == 'synthetic'
        driver = params(steps[f'{site.name}/driver'])
        assert (driver['feedback_states'], driver['feedback_topic'], driver['gps_relay']) == \
            ('true', 'ground_truth', 'true')
        assert 'relay_feedback' not in driver


def test_a_real_radio_replaces_the_fake_cars(tmp_path):
    site = dataclasses.replace(UCLA_CARS, radio='socket://10.0.0.5:4001')
    steps = plan_of(tmp_path, site)
    assert 'ucla/fake_microcar' not in steps
    driver = params(steps['ucla/driver'])
    assert driver['port'] == 'socket://10.0.0.5:4001'
    assert 'relay_feedback' not in driver  # real cars' reports are no camera's fixes


def test_real_player_hosts_replace_the_fake_servers(tmp_path):
    site = dataclasses.replace(UC_KHEPERAS, player_hosts=('k1', 'k2:6666', '10.0.0.13'))
    steps = plan_of(tmp_path, site)
    assert 'uc/fake_player' not in steps and 'uc/tracker' not in steps
    driver = params(steps['uc/driver'])
    assert driver['hosts'] == "['k1', 'k2:6666', '10.0.0.13']"
    assert (driver['feedback_states'], driver['gps_relay']) == ('true', 'false')


def test_a_real_camera_runs_the_tracker_whose_states_the_driver_relays(tmp_path, arena_file):
    site = dataclasses.replace(UC_KHEPERAS, cameras=('0', 'side=rtsp://cam/live'),
                               tracker_arena=arena_file, calibration='/lab/calibration.yaml')
    steps = plan_of(tmp_path, site)
    tracker = params(steps['uc/tracker'])
    assert tracker['cameras'] == '[top, side]'
    assert (tracker['camera.top.source'], tracker['camera.side.source']) == \
        ("'0'", "'rtsp://cam/live'")
    assert (tracker['arena_file'], tracker['calibration_file']) == \
        (arena_file, '/lab/calibration.yaml')
    driver = params(steps['uc/driver'])
    assert (driver['feedback_states'], driver['gps_relay']) == ('false', 'true')
    assert 'feedback_topic' not in driver
    assert 'uc/fake_player' in steps  # the fakes stay where no real source is given


def test_camera_none_runs_no_tracker(tmp_path):
    steps = plan_of(tmp_path, dataclasses.replace(UC_KHEPERAS, cameras=('none',)))
    assert 'uc/tracker' not in steps
    assert params(steps['uc/driver'])['gps_relay'] == 'false'


@pytest.mark.parametrize('changes, message', [
    ({'radio': 'serial:///dev/ttyUSB0'}, 'unknown scheme serial://'),
    ({'radio': 'ttyUSB0'}, "radio 'ttyUSB0': expected a device path"),
    ({'radio': 'socket://radio-host'}, "radio socket:// 'radio-host': expected HOST:PORT"),
    ({'testbed': 'khepera3', 'player_hosts': ('k1',)}, '1 Player hosts for 11 robots'),
    ({'player_hosts': ('k1',)}, 'Player hosts are for the khepera3 testbed'),
    ({'testbed': 'khepera3', 'radio': '/dev/ttyUSB0'}, 'a radio is for the microcar testbed'),
    ({'testbed': 'khepera3', 'robots': '1', 'leader': None, 'player_hosts': ('k1:70000',)},
     "Player host 'k1:70000': expected HOST:PORT"),
    ({'cameras': ('/no/such/video.mp4',)}, "camera top: '/no/such/video.mp4' is no camera"),
    ({'cameras': ('/dev/video0',)}, 'a real camera needs the arena file'),
    ({'cameras': ('a=0', 'a=1')}, "camera name 'a' given twice"),
    ({'cameras': ('none', '0')}, 'camera none (no tracker) goes alone'),
    ({'testbed': 'tracked', 'cameras': ('/dev/video0',), 'tracker_arena': __file__},
     'a real camera sees real robots'),
    ({'testbed': 'virtual', 'cameras': ('synthetic',)}, 'the virtual testbed has no tracker'),
    ({'cameras': ('0',), 'tracker_arena': '/no/arena.yaml'},
     "tracker arena '/no/arena.yaml': no such file")])
def test_bad_hardware_sources_are_named(tmp_path, changes, message):
    with pytest.raises(PlanError) as caught:
        site_plan(dataclasses.replace(UCLA_CARS, **changes), tmp_path)
    assert message in str(caught.value)


def test_preflight_finds_fakes_started_by_hand_and_names_what_does_not_answer():
    cars = FakeMicrocarServer(FakeFirmware.create({1: Pose(0.0, 0.0, 0.0)}),
                              transport='tcp').start()
    robot = FakePlayerServer(Pose(0.0, 0.0, 0.0)).start()
    player = f'127.0.0.1:{robot.address[1]}'
    try:
        assert hardware.preflight(cars.url, (player,), [('top', 'synthetic')]) == []
        nowhere = f'127.0.0.1:{closed_port()}'
        warnings = hardware.preflight(
            f'socket://{nowhere}', (player, nowhere, cars.url[len('socket://'):]),
            [('top', '/dev/video99'), ('side', f'rtsp://{nowhere}/live')])
    finally:
        cars.stop()
        robot.stop()
    assert warnings[0].startswith(f'radio socket://{nowhere}: unreachable:')
    assert warnings[1].startswith(f'Player host {nowhere}: unreachable')
    assert 'answers, but not as a Player server' in warnings[2]
    assert 'camera top (/dev/video99): no such device /dev/video99' in warnings[3]
    assert warnings[4].startswith(f'camera side (rtsp://{nowhere}/live): unreachable')
    assert len(warnings) == 5
    assert hardware.preflight('/dev/no-radio') == [
        'radio /dev/no-radio: no such device (is the radio plugged in? ls /dev/serial/by-id)']


def site(capsys, *args):
    """Run ``site`` (what scripts/site.sh runs) in-process; return (status, stdout, stderr)."""
    status = bringup.main(list(args))
    out, err = capsys.readouterr()
    return status, out, err


def test_site_check_and_print_with_real_sources(tmp_path, capsys):
    robot = FakePlayerServer(Pose(0.0, 0.0, 0.0)).start()
    try:
        args = ('uc', '--testbed', 'khepera3', '--robots', '101', '--role', 'none',
                '--run-dir', str(tmp_path))
        good = site(capsys, *args, '--player-hosts', f'127.0.0.1:{robot.address[1]}',
                    '--check')
        nowhere = f'127.0.0.1:{closed_port()}'
        bad = site(capsys, *args, '--player-hosts', nowhere, '--check')
        printed = site(capsys, *args, '--player-hosts', nowhere, '--print')
    finally:
        robot.stop()
    assert good[0] == 0, good[2]
    assert 'every real hardware source answers' in good[2]
    assert bad[0] == 1
    assert f'site: warning: Player host {nowhere}: unreachable' in bad[2]
    assert printed[0] == 0, printed[2]
    names = [name for _, name, _, _ in printed_steps(printed[1])]
    assert 'uc/fake_player' not in names and 'uc/driver' in names
    refused = site(capsys, *args, '--player-hosts', 'a,b', '--print')
    assert refused[0] == 1 and '2 Player hosts for 1 robots' in refused[2]


def test_site_script_passes_the_hardware_options_on(tmp_path):
    result = site_script('ucla', '--testbed', 'microcar', '--radio', '/dev/no-radio',
                         '--run-dir', str(tmp_path), '--check')
    assert result.returncode == 1
    assert 'site: warning: radio /dev/no-radio: no such device' in result.stderr


def test_runner_options_name_each_sites_sources(tmp_path, arena_file):
    args = build_parser().parse_args([
        '3', '--uc-testbed', 'khepera3', '--ucla-radio', 'rfc2217://radio:2217',
        '--ucla-camera', '/dev/video2', '--ucla-tracker-arena', arena_file,
        '--uc-player-hosts', ','.join(f'k{k}' for k in range(10)), '--uc-camera', 'none'])
    sources = hardware_sources(args)
    assert sources == {'ucla': {'radio': 'rfc2217://radio:2217', 'cameras': ('/dev/video2',),
                                'tracker_arena': arena_file},
                       'uc': {'player_hosts': tuple(f'k{k}' for k in range(10)),
                              'cameras': ('none',)}}
    uc, ucla = experiment_sites('3', 40, 7447, uc_testbed='khepera3',
                                hardware_sources=sources)
    assert (ucla.radio, uc.player_hosts[0]) == ('rfc2217://radio:2217', 'k0')
    assert 'ucla/fake_microcar' not in plan_of(tmp_path, ucla)
    with pytest.raises(PlanError, match="sites \\['uc'\\], which experiment 1 does not run"):
        experiment_sites('1', 40, 7447, hardware_sources={'uc': {'radio': 'x'}})
    with pytest.raises(PlanError, match="\\['robots'\\] are no hardware sources"):
        experiment_sites('2', 40, 7447, hardware_sources={'uc': {'robots': '1'}})


def test_runner_refuses_a_bad_source_before_making_a_run_folder(tmp_path, capsys):
    out = tmp_path / 'run'
    status = experiment.main(['3', '--ucla-radio', 'serial://x', '--out', str(out),
                              '--no-progress'])
    assert status == 1
    assert "experiment: radio 'serial://x': unknown scheme serial://" in \
        capsys.readouterr().err
    assert not out.exists()
    assert experiment.main(['netem', '--uc-camera', '0']) == 1
    assert 'real hardware options are for experiments 1-3, not netem' in \
        capsys.readouterr().err
