"""The driver node's logic without ROS: latest command per robot, watchdog, headings, status.

Pure module. Times are seconds of a monotonic clock passed in by the caller (the node uses
``time.monotonic``), so tests and benchmarks control time. Velocities are arena-frame m/s,
headings rad.

Commands may come from several publishers (the controller for the followers, the leader node
for the leader), each listing only some robots: the core keeps the latest command of each
robot id with its arrival time. A robot whose command is older than ``watchdog_timeout_s``
is stopped (and kept stopped by every ``tick``) until a fresh command arrives.

A command needs the robot's heading. It comes from the site's ``states`` (the tracker) or,
failing that, from the robot's own report (odometry, telemetry); with neither fresher than
``heading_timeout_s`` the robot is stopped and the status says why.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
import gc
import math
from typing import Any

import numpy as np

from testbed_drivers.errors import DriverConfigError
from testbed_drivers.registry import Actuation, Feedback, RobotDriver


def _plain(values: Iterable[Any]) -> list[Any]:
    """Return ``values`` as a list of Python numbers.

    One ``tolist`` for a numpy array: iterating a small array element by element makes a
    numpy scalar (or a row view) per item, many times slower than Python floats when the
    code runs cold, as it does at 20 Hz.
    """
    if isinstance(values, np.ndarray):
        return values.tolist()
    return list(values)


def freeze_startup_objects() -> None:
    """Collect once, then move every object alive now out of the collector's reach.

    Call after a node's start-up (imports, parameters, driver): the imported modules'
    objects then no longer make each full collection scan tens of thousands of objects
    (a stall of milliseconds in the middle of a command), and the collector only tracks
    what the running node allocates. Objects that die later are still freed by reference
    counting; only cycles among the frozen objects are never collected.
    """
    gc.collect()
    gc.freeze()


@dataclass(slots=True)
class RobotSlot:
    """What the core knows about one robot.

    Attributes:
        robot_id: The robot.
        command: Latest commanded arena velocity (vx, vy), m/s, or None before any.
        command_s: Arrival time of that command, s.
        actuation: The actuation last sent (None: the last thing sent was a stop).
        watchdog_stopped: True while stopped for want of a fresh command.
        heading: Latest heading from ``states``, rad, and its arrival time.
        sent_s: When its actuation was last sent, s.
        error: Last problem of this robot's command path ('' when none).

    """

    robot_id: int
    command: tuple[float, float] | None = None
    command_s: float = -math.inf
    actuation: Actuation | None = None
    watchdog_stopped: bool = True
    heading: float | None = None
    heading_s: float = -math.inf
    sent_s: float = -math.inf
    error: str = ''


@dataclass(frozen=True)
class RobotReport:
    """One robot's status row, as ``RobotStatus`` carries it."""

    robot_id: int
    connected: bool
    watchdog_stopped: bool
    command_age_s: float
    command_vx: float
    command_vy: float
    actuation: tuple[float, ...]
    error: str


class DriverCore:
    """Latest command per robot, watchdog and heading bookkeeping in front of a driver."""

    def __init__(self, driver: RobotDriver, robot_ids: Sequence[int],
                 watchdog_timeout_s: float, heading_timeout_s: float,
                 resend_period_s: float = 0.0) -> None:
        """Serve ``robot_ids`` through ``driver``.

        Args:
            driver: The driver that talks to the robots.
            robot_ids: The site's robots served by this driver; commands for others are
                reported and ignored.
            watchdog_timeout_s: A robot with no command for this long is stopped, s.
            heading_timeout_s: Oldest heading (state or self-report) a command may use, s.
            resend_period_s: ``tick`` re-sends a robot's actuation only when nothing was
                sent to it for this long (a radio's bandwidth is scarce), s; 0: every tick.

        """
        if len(set(robot_ids)) != len(robot_ids) or not robot_ids:
            raise DriverConfigError(
                f'robot_ids must be unique and non-empty, got {list(robot_ids)}')
        if not watchdog_timeout_s > 0.0 or not heading_timeout_s > 0.0:
            raise DriverConfigError('watchdog_timeout_s and heading_timeout_s must be > 0')
        self.driver = driver
        self.watchdog_timeout_s = watchdog_timeout_s
        self.heading_timeout_s = heading_timeout_s
        self.resend_period_s = resend_period_s
        self.slots = {int(robot_id): RobotSlot(int(robot_id)) for robot_id in robot_ids}
        self.unknown_ids: set[int] = set()

    def on_commands(self, ids: Iterable[int], velocities: np.ndarray | Iterable[Sequence[float]],
                    now_s: float) -> None:
        """Take a command array (ids, velocities (N, 2) m/s) and apply it at once."""
        targets: list[RobotSlot] = []
        slots = self.slots
        for robot_id, (vx, vy) in zip(_plain(ids), _plain(velocities)):
            slot = slots.get(robot_id)
            if slot is None:
                self.unknown_ids.add(int(robot_id))
                continue
            slot.command = (float(vx), float(vy))
            slot.command_s = now_s
            targets.append(slot)
        if targets:
            self._apply(targets, now_s)

    def on_headings(self, ids: Iterable[int], theta: Iterable[float], now_s: float) -> None:
        """Record the tracker's headings (rad) of the robots in a state matrix."""
        slots = self.slots
        for robot_id, heading in zip(_plain(ids), _plain(theta)):
            slot = slots.get(robot_id)
            if slot is not None:
                slot.heading = float(heading)
                slot.heading_s = now_s

    def tick(self, now_s: float) -> None:
        """Re-send each robot's actuation from its latest command, or stop it (watchdog).

        Only robots that were sent nothing for ``resend_period_s``: a robot whose command
        just went out is not sent it again. A stale command is older than the watchdog
        timeout, hence always due.
        """
        # A small tolerance so a tick a hair early (timer jitter) still counts as due.
        due_before = now_s - 0.9 * self.resend_period_s
        due = [slot for slot in self.slots.values() if slot.sent_s <= due_before]
        if due:
            self._apply(due, now_s)

    def stop_all(self) -> None:
        """Stop every robot now (shutdown)."""
        for slot in self.slots.values():
            slot.actuation = None
            slot.watchdog_stopped = True
        self.driver.send(dict.fromkeys(self.slots))

    def _apply(self, slots: Sequence[RobotSlot], now_s: float) -> None:
        actuations: dict[int, Actuation | None] = {}
        reports: Mapping[int, Feedback] | None = None  # asked for once, only when needed
        convert = self.driver.convert
        watchdog_timeout_s = self.watchdog_timeout_s
        heading_timeout_s = self.heading_timeout_s
        for slot in slots:
            actuation: Actuation | None = None
            command = slot.command
            if command is None or now_s - slot.command_s > watchdog_timeout_s:
                slot.watchdog_stopped = True
            else:
                slot.watchdog_stopped = False
                heading = slot.heading
                if heading is None or now_s - slot.heading_s > heading_timeout_s:
                    if reports is None:
                        reports = self.driver.feedback()
                    report = reports.get(slot.robot_id)
                    heading = (report.theta if report is not None
                               and now_s - report.received_s <= heading_timeout_s else None)
                if heading is None:
                    slot.error = (f'no heading fresher than {heading_timeout_s:.2f} s '
                                  '(no state or self-report): robot held stopped')
                else:
                    if slot.error and slot.error.startswith('no heading'):
                        slot.error = ''
                    actuation = convert(slot.robot_id, command[0], command[1], heading)
            slot.actuation = actuation
            slot.sent_s = now_s
            actuations[slot.robot_id] = actuation
        self.driver.send(actuations)

    def reports(self, now_s: float) -> list[RobotReport]:
        """Return each robot's status row, in ``robot_ids`` order."""
        rows = []
        zeros = tuple(0.0 for _ in self.driver.actuation_names)
        for slot in self.slots.values():
            link = self.driver.link(slot.robot_id)
            command = slot.command or (0.0, 0.0)
            rows.append(RobotReport(
                robot_id=slot.robot_id, connected=link.connected,
                watchdog_stopped=slot.watchdog_stopped,
                command_age_s=now_s - slot.command_s if slot.command is not None else math.inf,
                command_vx=command[0], command_vy=command[1],
                actuation=slot.actuation if slot.actuation is not None else zeros,
                error='; '.join(error for error in (link.error, slot.error) if error)))
        return rows

    def feedback_columns(self, now_s: float,
                         max_age_s: float) -> tuple[Mapping[str, list[float]], float]:
        """Return the robots' fresh self-reports as StateMatrix columns (ids, x, y, ...).

        Args:
            now_s: Current time, s.
            max_age_s: Reports older than this are left out, s.

        Returns:
            The columns, and the arrival time of the oldest report included (``now_s`` when
            none): the matrix's honest measurement time.

        """
        columns: dict[str, list[float]] = {
            'ids': [], 'x': [], 'y': [], 'vx': [], 'vy': [], 'theta': []}
        oldest_s = now_s
        reports = self.driver.feedback()
        for robot_id in self.slots:
            report = reports.get(robot_id)
            if report is None or now_s - report.received_s > max_age_s:
                continue
            oldest_s = min(oldest_s, report.received_s)
            columns['ids'].append(robot_id)
            for name in ('x', 'y', 'vx', 'vy', 'theta'):
                columns[name].append(getattr(report, name))
        return columns, oldest_s
