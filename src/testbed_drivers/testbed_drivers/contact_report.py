"""The contact diagnostic fleet_sim and the fakes publish, and the fakes' reporter node.

``contacts_message`` turns a ``contacts.ContactTracker`` into the ``DiagnosticArray`` that
fleet_sim publishes on ``fleet_sim/contacts`` (the topic the recorder and the experiment
analysis read: the simulated bodies' contacts, whoever simulates them). ``ContactReporter``
is the node a fake (``fake_microcar``, ``fake_player`` with ``--contacts-site``) runs in
its own process: it polls the fake's true poses, updates a ``body_watch.BodyWatch``, logs
each contact when it starts and ends (as fleet_sim does) and publishes the diagnostic.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
import threading
import time

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
import rclpy
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.signals import SignalHandlerOptions
from swarm_msgs_py.fault_log import FaultLog, log_events
from swarm_msgs_py.kinematics import Pose

from testbed_drivers.body_watch import BodyWatch
from testbed_drivers.contacts import ContactTracker, report_contacts

CONTACTS_TOPIC = 'fleet_sim/contacts'
"""Where the simulated bodies' contacts go (in the site's namespace)."""
_CONTACT_LOG_PERIOD_S = 10.0


def contacts_message(tracker: ContactTracker, name: str, site: str,
                     extra: Mapping[str, str], stamp: object) -> DiagnosticArray:
    """Return the contact diagnostic: the tracker's summary and ``extra`` as key values."""
    summary = {**tracker.summary(), **extra}
    touching = len(tracker.touching_pairs), len(tracker.touching_walls)
    status = DiagnosticStatus(
        level=DiagnosticStatus.WARN if any(touching) else DiagnosticStatus.OK,
        name=f'{name}: body contacts', hardware_id=site,
        message=(f'{touching[0]} pairs in contact, {touching[1]} robots at a wall'
                 if any(touching) else 'no contact'),
        values=[KeyValue(key=key, value=value) for key, value in summary.items()])
    message = DiagnosticArray(status=[status])
    message.header.stamp = stamp
    return message


class ContactReporter(Node):
    """Watches a fake's robots' bodies and publishes their contacts (``CONTACTS_TOPIC``)."""

    def __init__(self, name: str, site: str, watch: BodyWatch,
                 poses: Callable[[], Mapping[int, Pose]], extra: Mapping[str, str],
                 rate_hz: float = 50.0, publish_hz: float = 2.0) -> None:
        """Poll ``poses`` at ``rate_hz``; publish at ``publish_hz`` in namespace ``/site``."""
        super().__init__(name, namespace=f'/{site}')
        self._name, self._site = name, site
        self._watch, self._poses, self._extra = watch, poses, dict(extra)
        self._log = FaultLog(repeat_s=_CONTACT_LOG_PERIOD_S, quiet_s=1.0)
        self._publisher = self.create_publisher(DiagnosticArray, CONTACTS_TOPIC, 10)
        self.create_timer(1.0 / rate_hz, self._update)
        self.create_timer(1.0 / publish_hz, self._publish)

    def _update(self) -> None:
        events = self._watch.update(self._poses())
        log_events(self.get_logger(), report_contacts(
            self._log, events, self._watch.tracker, time.monotonic()))

    def _publish(self) -> None:
        self._publisher.publish(contacts_message(
            self._watch.tracker, self._name, self._site, self._extra,
            self.get_clock().now().to_msg()))


def report_until(done: threading.Event, name: str, site: str, watch: BodyWatch,
                 poses: Callable[[], Mapping[int, Pose]], extra: Mapping[str, str]) -> None:
    """Run a ``ContactReporter`` (ROS from the environment) until ``done`` is set.

    The fake keeps its own SIGINT/SIGTERM handlers (they set ``done``): rclpy installs none.
    """
    rclpy.init(signal_handler_options=SignalHandlerOptions.NO)
    try:
        node = ContactReporter(name, site, watch, poses, extra)
        executor = SingleThreadedExecutor()
        executor.add_node(node)

        def spin() -> None:
            try:
                executor.spin()
            except ExternalShutdownException:
                pass

        thread = threading.Thread(target=spin, name='contact-reporter', daemon=True)
        thread.start()
        done.wait()
        executor.shutdown(timeout_sec=1.0)
        thread.join(timeout=2.0)
        node.destroy_node()
    finally:
        rclpy.try_shutdown()
