"""The fake devices' command lines, and the mixed experiment's site run as processes."""

from __future__ import annotations

import contextlib
import os
import pathlib
import re
import select
import signal
import subprocess
import sys
import time

from diagnostic_msgs.msg import DiagnosticArray
import pytest
import rclpy
from swarm_msgs.msg import CommandArray, RobotCommand, StateMatrix
from swarm_msgs_py import qos
from swarm_testing.ros import DISCOVERY_TIMEOUT_S, executor_for, ros_context, spin_until
from swarm_testing.waiting import wait_for

from testbed_drivers.registry import create_driver, DriverConfig

PACKAGE_ROOT = pathlib.Path(__file__).resolve().parents[1]


class Running:
    """A child process whose stdout lines are read with a deadline; stopped on exit."""

    def __init__(self, *args: str, env: dict[str, str] | None = None) -> None:
        self.process = subprocess.Popen(
            [sys.executable, '-u', '-m', *args], cwd=PACKAGE_ROOT, env=env,
            stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
        self.output = ''

    def wait_line(self, pattern: str, timeout_s: float) -> re.Match[str]:
        deadline = time.monotonic() + timeout_s
        stdout = self.process.stdout.fileno()
        while True:
            match = re.search(pattern, self.output)
            if match:
                return match
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                raise TimeoutError(f'no line matching {pattern!r}; output:\n{self.output}')
            readable, _, _ = select.select([stdout], [], [], remaining)
            if readable:
                chunk = os.read(stdout, 65536)
                if not chunk:
                    raise TimeoutError(
                        f'process ended without {pattern!r}; output:\n{self.output}')
                self.output += chunk.decode(errors='replace')

    def stop(self) -> int:
        if self.process.poll() is None:
            self.process.send_signal(signal.SIGINT)
            try:
                self.process.wait(timeout=10.0)
            except subprocess.TimeoutExpired:
                self.process.kill()
                self.process.wait(timeout=5.0)
        self.process.stdout.close()
        return self.process.returncode


@pytest.fixture
def running():
    children: list[Running] = []

    def start(*args: str, env: dict[str, str] | None = None) -> Running:
        child = Running(*args, env=env)
        children.append(child)
        return child

    yield start
    for child in reversed(children):
        child.stop()


@contextlib.contextmanager
def connected_driver(name, **config):
    """Yield a driver ``name`` of ``DriverConfig(**config)``, connecting; close it after."""
    driver = create_driver(name, DriverConfig(**config))
    driver.connect()
    try:
        yield driver
    finally:
        driver.close()


@pytest.mark.parametrize('transport', ['pty', 'tcp'])
def test_fake_microcar_prints_a_port_the_driver_can_use(running, transport):
    fake = running('testbed_drivers.fake_microcar', '--robots', '4,5', '--transport',
                   transport, '--poses', '0.5,0.5,0;1,1,1.5')
    url = fake.wait_line(r'on port (\S+)', 10.0).group(1)
    with connected_driver('microcar', robot_ids=(4, 5), port=url) as driver:
        wait_for(lambda: set(driver.feedback()) == {4, 5}, 5.0, 'telemetry from the process')
        assert driver.feedback()[5].theta == pytest.approx(1.5)
    assert fake.stop() == 0


def test_fake_player_prints_one_address_per_robot(running):
    fake = running('testbed_drivers.fake_player', '--robots', '7,8', '--base-port', '0')
    fake.wait_line(r'robot 8 at \S+', 10.0)
    hosts = tuple(re.findall(r'robot \d+ at (\S+)', fake.output))
    with connected_driver('khepera3', robot_ids=(7, 8), hosts=hosts,
                          reset_odometry_on_connect=False) as driver:
        wait_for(lambda: set(driver.feedback()) == {7, 8}, 5.0, 'odometry from the process')
        assert driver.feedback()[8].x == pytest.approx(0.3)  # the fake's default row
    assert fake.stop() == 0


def test_fake_microcar_rejects_bad_arguments(running):
    fake = running('testbed_drivers.fake_microcar', '--robots', '1,2', '--poses', '0,0,0')
    fake.wait_line(r'fake_microcar: --poses: 1 poses for 2 robots', 10.0)
    assert fake.process.wait(timeout=10.0) == 1
    fake = running('testbed_drivers.fake_microcar', '--robots', '1,2', '--silent', '3')
    fake.wait_line(r'silent cars \[3\] are not among the cars \[1, 2\]', 10.0)
    assert fake.process.wait(timeout=10.0) == 1
    fake = running('testbed_drivers.fake_microcar', '--robots', '1,x')
    fake.wait_line(r"--robots: '1,x' is not a list of integer ids", 10.0)
    assert fake.process.wait(timeout=10.0) == 1
    fake = running('testbed_drivers.fake_microcar', '--transport', 'serial')
    fake.wait_line(r'invalid choice', 10.0)
    assert fake.process.wait(timeout=10.0) == 2  # argparse's own usage error


def test_fake_microcar_silent_option_mutes_one_car(running):
    fake = running('testbed_drivers.fake_microcar', '--robots', '4,5', '--silent', '5')
    url = fake.wait_line(r'on port (\S+) \(silent, no telemetry: \[5\]\)', 10.0).group(1)
    with connected_driver('microcar', robot_ids=(4, 5), port=url,
                          telemetry_timeout_s=0.3) as driver:
        wait_for(lambda: driver.link(4).connected, 5.0, 'telemetry of car 4')
        wait_for(lambda: time.monotonic() - driver.feedback()[4].received_s < 0.2
                 and 'since the radio opened' in driver.link(5).error, 5.0,
                 'car 5 reported silent while car 4 talks')
        assert not driver.link(5).connected and 5 not in driver.feedback()
    assert fake.stop() == 0


def test_mixed_experiment_site_real_driver_path_publishes_states(running, ros_domain):
    """Experiment 3's real side: fake firmware + driver executable, no tracker."""
    fake = running('testbed_drivers.fake_microcar', '--robots', '1,2', '--poses',
                   '0.5,0.5,0;1.0,0.5,0')
    url = fake.wait_line(r'on port (\S+)', 10.0).group(1)
    env = {**os.environ, 'ROS_DOMAIN_ID': str(ros_domain)}
    running('testbed_drivers.driver_node', '--ros-args', '-r', '__ns:=/mixed', '-p',
            'site:=ucla', '-p', 'driver:=microcar', '-p', 'robot_ids:=[1, 2]', '-p',
            f'port:={url}', '-p', 'feedback_states:=true', '-p', 'leader_id:=1', env=env)
    with ros_context(ros_domain) as context, executor_for(context) as executor:
        probe = rclpy.create_node('probe', context=context, namespace='/mixed')
        states: list[StateMatrix] = []
        probe.create_subscription(StateMatrix, 'states', states.append, qos.STATE_QOS)
        commands = probe.create_publisher(CommandArray, 'commands', qos.COMMAND_QOS)
        probe.create_timer(0.05, lambda: commands.publish(CommandArray(
            site='ucla', commands=[RobotCommand(id=1, vx=0.2, vy=0.0)])))
        executor.add_node(probe)
        spin_until(executor, lambda: any(len(m.ids) == 2 and m.x[0] > 0.6 for m in states),
                   DISCOVERY_TIMEOUT_S + 10, 'states showing car 1 driving east')
        last = states[-1]
        assert last.site == 'ucla' and last.leader_id == 1
        assert last.x[1] == pytest.approx(1.0, abs=0.01)  # car 2 was never commanded
        probe.destroy_node()


@pytest.mark.parametrize('fake', ['fake_microcar', 'fake_player'])
def test_a_fake_publishes_its_robots_body_contacts_like_fleet_sim(running, ros_domain, fake):
    # Two robots placed overlapping: one contact, published on fleet_sim/contacts.
    env = {**os.environ, 'ROS_DOMAIN_ID': str(ros_domain)}
    running(f'testbed_drivers.{fake}', '--robots', '1,2', '--poses', '1.0,1.0,0;1.05,1.0,0',
            '--contacts-site', 'lab', *(('--base-port', '0') if fake == 'fake_player' else ()),
            env=env)
    with ros_context(ros_domain) as context, executor_for(context) as executor:
        probe = rclpy.create_node('probe', context=context, namespace='/lab')
        reports: list[DiagnosticArray] = []
        probe.create_subscription(DiagnosticArray, 'fleet_sim/contacts', reports.append, 10)
        executor.add_node(probe)
        spin_until(executor, lambda: reports, DISCOVERY_TIMEOUT_S + 10,
                   f'a contact report from {fake}')
        (status,) = reports[-1].status
        values = {item.key: item.value for item in status.values}
        assert status.name == f'{fake}: body contacts' and status.hardware_id == 'lab'
        assert (values['pair_contacts'], values['pairs_in_contact']) == ('1', '1-2')
        assert values['robot_profile'] == ('microcar' if fake == 'fake_microcar'
                                           else 'khepera3')
        probe.destroy_node()


def test_driver_start_up_error_is_one_log_line_and_status_1(running, ros_domain):
    env = {**os.environ, 'ROS_DOMAIN_ID': str(ros_domain)}
    driver = running('testbed_drivers.driver_node', '--ros-args', '-p', 'driver:=roomba',
                     env=env)
    driver.wait_line(r"cannot start: driver 'roomba': unknown driver 'roomba'; available: "
                     r'fake, khepera3, microcar', 20.0)
    assert driver.process.wait(timeout=20.0) == 1
    assert 'Traceback' not in driver.output


def test_a_killed_player_server_is_logged_once_when_lost_and_once_back(running, ros_domain):
    """Issue 17: a killed fake Player server: one line when lost, one when back, not per retry."""
    fake = running('testbed_drivers.fake_player', '--robots', '7', '--base-port', '0')
    host = fake.wait_line(r'robot 7 at (\S+)', 10.0).group(1)
    env = {**os.environ, 'ROS_DOMAIN_ID': str(ros_domain)}
    driver = running('testbed_drivers.driver_node', '--ros-args', '-p', 'driver:=khepera3',
                     '-p', 'robot_ids:=[7]', '-p', f"hosts:=['{host}']", '-p',
                     'reconnect_period_s:=0.05', env=env)
    driver.wait_line(rf'robot 7: Player {host} subscribed \(position2d:0, Player v3.0.2\)',
                     20.0)
    fake.process.kill()
    driver.wait_line(rf'robot 7: Player {host} lost: .*; reconnecting every 0.05 s', 20.0)
    port = host.rsplit(':', 1)[1]
    fake = running('testbed_drivers.fake_player', '--robots', '7', '--base-port', port)
    fake.wait_line(r'robot 7 at ', 10.0)
    back = driver.wait_line(rf'robot 7: Player {host} subscribed again after [0-9.]+ s '
                            r'without a link \((\d+) failed attempts?\)', 20.0)
    assert int(back.group(1)) >= 1
    # Subscribed, lost, back: not one line per retry.
    assert driver.output.count(f'robot 7: Player {host}') == 3
