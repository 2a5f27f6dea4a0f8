"""The driver core: latest command per robot, watchdog, headings, status rows."""

import math

import numpy as np
import pytest

from testbed_drivers.driver_core import DriverCore
from testbed_drivers.errors import DriverConfigError
from testbed_drivers.fake_driver import FakeDriver
from testbed_drivers.registry import (create_driver, driver_names, DriverConfig,
                                      register_driver, RobotDriver)


class Clock:
    def __init__(self):
        self.now = 100.0

    def __call__(self):
        return self.now


@pytest.fixture
def setup():
    clock = Clock()
    driver = FakeDriver(DriverConfig(robot_ids=(1, 2, 3)), clock=clock)
    core = DriverCore(driver, [1, 2, 3], watchdog_timeout_s=0.5, heading_timeout_s=0.5)
    return clock, driver, core


def test_registry_lists_and_creates_the_builtin_drivers():
    assert {'microcar', 'khepera3', 'fake'} <= set(driver_names())
    driver = create_driver('fake', DriverConfig(robot_ids=(1,)))
    assert isinstance(driver, RobotDriver) and driver.name == 'fake'
    with pytest.raises(DriverConfigError, match="unknown driver 'roomba'; available: "):
        create_driver('roomba', DriverConfig(robot_ids=(1,)))
    with pytest.raises(DriverConfigError, match='already registered'):
        register_driver('fake', FakeDriver)


def test_driver_configuration_errors_name_the_problem():
    with pytest.raises(DriverConfigError, match='serial port URL'):
        create_driver('microcar', DriverConfig(robot_ids=(1,)))
    with pytest.raises(DriverConfigError, match='0..254'):
        create_driver('microcar', DriverConfig(robot_ids=(1, 300), port='loop://'))
    with pytest.raises(DriverConfigError, match='one Player host per robot'):
        create_driver('khepera3', DriverConfig(robot_ids=(1, 2), hosts=('a',)))


def test_commands_from_two_publishers_are_kept_per_robot(setup):
    clock, driver, core = setup
    core.on_commands([1, 2], np.array([[0.1, 0.0], [0.2, 0.0]]), clock.now)
    clock.now += 0.1
    core.on_commands([3], np.array([[0.15, 0.0]]), clock.now)  # the leader node
    rows = {row.robot_id: row for row in core.reports(clock.now)}
    assert [rows[k].command_vx for k in (1, 2, 3)] == [0.1, 0.2, 0.15]
    assert not any(rows[k].watchdog_stopped for k in (1, 2, 3))
    assert all(driver.wheels(k)[0] > 0 for k in (1, 2, 3))
    assert rows[1].command_age_s == pytest.approx(0.1)


def test_watchdog_stops_a_robot_whose_command_is_stale(setup):
    clock, driver, core = setup
    core.on_commands([1, 2], np.array([[0.1, 0.0], [0.1, 0.0]]), clock.now)
    clock.now += 0.3
    core.on_commands([2], np.array([[0.1, 0.0]]), clock.now)
    clock.now += 0.25  # robot 1: 0.55 s old, robot 2: 0.25 s
    core.tick(clock.now)
    assert driver.wheels(1) == (0.0, 0.0)
    assert driver.wheels(2) != (0.0, 0.0)
    rows = {row.robot_id: row for row in core.reports(clock.now)}
    assert rows[1].watchdog_stopped and not rows[2].watchdog_stopped
    assert rows[1].actuation == (0.0, 0.0)
    # A fresh command releases it.
    core.on_commands([1], np.array([[0.1, 0.0]]), clock.now)
    assert driver.wheels(1) != (0.0, 0.0)


def test_tick_resends_only_robots_not_sent_to_within_the_period():
    clock = Clock()
    driver = FakeDriver(DriverConfig(robot_ids=(1, 2)), clock=clock)
    core = DriverCore(driver, [1, 2], 0.5, 0.5, resend_period_s=0.05)
    core.tick(clock.now)
    sends = driver.sends
    clock.now += 0.03
    core.on_commands([1], np.array([[0.1, 0.0]]), clock.now)
    clock.now += 0.02
    core.tick(clock.now)  # robot 2 is due (0.05 s), robot 1 got its command 0.02 s ago
    assert driver.sends == sends + 2
    assert core.slots[1].sent_s == pytest.approx(clock.now - 0.02)
    assert core.slots[2].sent_s == clock.now
    clock.now += 0.001
    core.tick(clock.now)  # nobody due
    assert driver.sends == sends + 2


def test_robots_never_commanded_are_held_stopped_with_infinite_age(setup):
    clock, driver, core = setup
    core.tick(clock.now)
    row = core.reports(clock.now)[0]
    assert row.watchdog_stopped and math.isinf(row.command_age_s)
    assert driver.wheels(1) == (0.0, 0.0)


def test_unknown_ids_are_reported_not_applied(setup):
    clock, driver, core = setup
    core.on_commands([1, 99], np.array([[0.1, 0.0], [0.1, 0.0]]), clock.now)
    assert core.unknown_ids == {99}
    assert driver.wheels(1) != (0.0, 0.0)


class HeadinglessDriver(FakeDriver):
    def feedback(self):
        return {}


def test_command_without_any_heading_stops_the_robot_and_says_why():
    clock = Clock()
    driver = HeadinglessDriver(DriverConfig(robot_ids=(1,)), clock=clock)
    core = DriverCore(driver, [1], 0.5, 0.2)
    core.on_commands([1], np.array([[0.1, 0.0]]), clock.now)
    assert driver.wheels(1) == (0.0, 0.0)
    assert 'no heading fresher than 0.20 s' in core.reports(clock.now)[0].error
    core.on_headings([1], [0.0], clock.now)
    core.tick(clock.now)
    assert driver.wheels(1)[0] > 0
    assert core.reports(clock.now)[0].error == ''
    clock.now += 0.3  # heading now stale, command still fresh
    core.tick(clock.now)
    assert driver.wheels(1) == (0.0, 0.0)


def test_tracker_heading_wins_over_self_report(setup):
    clock, driver, core = setup
    core.on_headings([1], [math.pi / 2], clock.now)  # tracker: facing +y; fake thinks +x
    core.on_commands([1], np.array([[0.0, 0.2]]), clock.now)
    left, right = driver.wheels(1)
    assert left == pytest.approx(right) and left > 0


def test_core_rejects_bad_configuration():
    driver = FakeDriver(DriverConfig(robot_ids=(1,)))
    with pytest.raises(DriverConfigError, match='unique'):
        DriverCore(driver, [1, 1], 0.5, 0.5)
    with pytest.raises(DriverConfigError, match='> 0'):
        DriverCore(driver, [1], 0.0, 0.5)


def test_feedback_columns_hold_fresh_self_reports(setup):
    clock, driver, core = setup
    columns, oldest_s = core.feedback_columns(clock.now, 0.5)
    assert columns['ids'] == [1, 2, 3] and oldest_s == clock.now
    assert columns['x'] == pytest.approx([0.0, 0.3, 0.6])
    columns, oldest_s = core.feedback_columns(clock.now + 1.0, 0.5)
    assert columns['ids'] == [] and oldest_s == clock.now + 1.0
