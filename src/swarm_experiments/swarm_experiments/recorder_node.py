"""The ``recorder`` node: chosen topics of one site into a rosbag2 MCAP bag.

It does what ``ros2 bag record`` does for a fixed list of topics, where rosbag2 is not
available (PyPI ROS): it looks for the publishers of each topic, subscribes with ``raw=True``
once the topic exists (with a QoS compatible with every publisher: best effort if any offers
only that, transient local if all offer it, so latched paths arrive), and writes the CDR bytes
with their receive time. metadata.yaml is written when the node stops (SIGINT or SIGTERM).
Received messages reach the file at most ``flush_period_s`` (plus a quarter of it) after they
arrive, so a recorder killed with SIGKILL loses no more than that; ``reindex`` repairs the bag.
"""

from __future__ import annotations

import gc
import importlib
import pathlib
from typing import Any

from rclpy.exceptions import InvalidTopicNameException
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import (DurabilityPolicy, HistoryPolicy, LivelinessPolicy, QoSProfile,
                       ReliabilityPolicy)
from rclpy.topic_endpoint_info import TopicEndpointInfo
from rclpy.validate_topic_name import validate_topic_name
from swarm_experiments.bag import BagWriter, build_typestore, installed_msg_dirs, TopicQos
from swarm_experiments.errors import BagError
from swarm_experiments.plan import RECORDER_READY
from swarm_msgs_py.fault_log import FaultLog, log_events
from swarm_msgs_py.node_kit import declare, Param, run

# Topics of one site worth keeping (docs/architecture.md), relative to the node's namespace.
DEFAULT_TOPICS = (
    'states', 'remote/states', 'commands', 'ground_truth', 'leader/path', 'leader/reference',
    'controller/status', 'driver/status', 'bridge/link_stats', 'swarm/markers')

# The recorder keeps everything: a deep queue rides out a slow disk for a few seconds.
RECORD_DEPTH = 1000

PARAMETERS = (
    Param('bag_path', '', 'Bag directory to create (must not exist); required'),
    Param('topics', DEFAULT_TOPICS,
          'Topics to record, relative to the node namespace or absolute'),
    Param('peer_sites', Parameter.Type.STRING_ARRAY,
          "The other sites: remote/states in topics stands for each one's "
          'remote/<peer>/states (the bridge publishes one topic per peer); empty: '
          'remote/states as it is'),
    Param('storage', 'mcap', 'rosbag2 storage', choices=('mcap', 'sqlite3')),
    Param('discovery_period_s', 0.5,
          'How often to look for publishers of topics not yet recorded, s',
          low=0.05, high=10.0, live=True),
    Param('flush_period_s', 0.5,
          'Longest a received message waits in memory (all a SIGKILL loses, plus 25 %), s',
          low=0.05, high=0.8),
)


def peer_topics(topics: list[str], peers: list[str]) -> list[str]:
    """Return ``topics`` with ``remote/states`` replaced by each peer's topic (if ``peers``)."""
    if not peers:
        return topics
    return [name for topic in topics for name in (
        [f'remote/{peer}/states' for peer in peers] if topic == 'remote/states' else [topic])]


def message_class(msgtype: str) -> Any:
    """Return the generated class of ``pkg/msg/Name``; raise BagError if it cannot import."""
    parts = msgtype.split('/')
    if len(parts) != 3 or parts[1] != 'msg':
        raise BagError(f'type {msgtype!r} is not of the form package/msg/Name')
    try:
        return getattr(importlib.import_module(f'{parts[0]}.msg'), parts[2])
    except (ImportError, AttributeError) as error:
        raise BagError(f'cannot import message type {msgtype}: {error}') from None


def offered_qos(info: TopicEndpointInfo) -> TopicQos:
    """Return the QoS one publisher offers, in the bag's terms."""
    qos = info.qos_profile
    return TopicQos(
        reliability='best_effort' if qos.reliability == ReliabilityPolicy.BEST_EFFORT
        else 'reliable',
        durability='transient_local' if qos.durability == DurabilityPolicy.TRANSIENT_LOCAL
        else 'volatile',
        history='keep_all' if qos.history == HistoryPolicy.KEEP_ALL else 'keep_last',
        depth=int(qos.depth),
        deadline_ns=int(qos.deadline.nanoseconds),
        lifespan_ns=int(qos.lifespan.nanoseconds),
        liveliness='manual_by_topic' if qos.liveliness == LivelinessPolicy.MANUAL_BY_TOPIC
        else 'automatic',
        liveliness_lease_ns=int(qos.liveliness_lease_duration.nanoseconds))


def subscription_qos(offers: list[TopicQos]) -> QoSProfile:
    """Return a subscription QoS that matches every offered profile, as rosbag2 adapts it."""
    reliable = all(o.reliability == 'reliable' for o in offers)
    latched = bool(offers) and all(o.durability == 'transient_local' for o in offers)
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST, depth=RECORD_DEPTH,
        reliability=ReliabilityPolicy.RELIABLE if reliable else ReliabilityPolicy.BEST_EFFORT,
        durability=DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE)


class RecorderNode(Node):
    """Subscribes the configured topics as they appear and writes them to one bag."""

    def __init__(self, **kwargs: Any) -> None:
        """Read the parameters, open the bag, then start looking for the topics."""
        super().__init__('recorder', **kwargs)
        values = declare(self, PARAMETERS)
        if not values.bag_path:
            raise BagError('parameter bag_path is empty: say where to write the bag')
        topics = peer_topics(list(values.topics), list(values.peer_sites))
        for topic in topics:
            try:
                validate_topic_name(topic)
            except InvalidTopicNameException as error:
                reason = str(error).splitlines()[0]  # rclpy adds the name and a caret below
                raise BagError(f'parameter topics: {topic!r} is not a topic name: {reason}') \
                    from None
        self._topics = [self.resolve_topic_name(t) for t in topics]
        if not self._topics:
            raise BagError('parameter topics is empty: nothing to record')
        self._recording: dict[str, Any] = {}
        self.failed_writes: dict[str, int] = {}
        # Write and flush failures, per topic and cause: a line when each starts and ends.
        self._faults = FaultLog()
        self._refused: set[str] = set()
        self._bag = BagWriter(pathlib.Path(values.bag_path),
                              build_typestore(installed_msg_dirs()),
                              storage=values.storage,
                              flush_period_s=values.flush_period_s).open()
        # Last: the timer and the subscriptions _discover creates call back into a built node.
        self.add_post_set_parameters_callback(self._apply)
        self._discovery_timer = self.create_timer(values.discovery_period_s, self._discover)
        self._flush_timer = self.create_timer(self._bag.flush_check_period_s, self._flush)
        self.get_logger().info(
            f'{RECORDER_READY} {values.bag_path} ({values.storage}), {len(self._topics)} topics')
        self._discover()

    def _apply(self, parameters: list[Parameter]) -> None:
        for parameter in parameters:
            if parameter.name == 'discovery_period_s':
                self._discovery_timer.timer_period_ns = int(parameter.value * 1e9)

    @property
    def counts(self) -> dict[str, int]:
        """Messages written per topic so far."""
        return self._bag.counts

    def _discover(self) -> None:
        for topic in self._topics:
            if topic in self._recording or topic in self._refused:
                continue
            publishers = self.get_publishers_info_by_topic(topic)
            if not publishers:
                continue
            types = {p.topic_type for p in publishers}
            if len(types) != 1:
                self.get_logger().error(
                    f'{topic} is published with several types {sorted(types)}; not recorded')
                self._refused.add(topic)
                continue
            msgtype = types.pop()
            offers = [offered_qos(p) for p in publishers]
            try:
                cls = message_class(msgtype)
                self._bag.add_topic(topic, msgtype, offers)
            except BagError as error:
                self.get_logger().error(f'{topic} not recorded: {error}')
                self._refused.add(topic)
                continue
            self._recording[topic] = self.create_subscription(
                cls, topic, self._writer_for(topic), subscription_qos(offers), raw=True)
            self.get_logger().info(f'recording {topic} ({msgtype})')

    def _writer_for(self, topic: str) -> Any:
        def write(data: bytes) -> None:
            try:
                self._bag.write(topic, self.get_clock().now().nanoseconds, data)
            except (BagError, OSError) as error:
                # A full disk must not kill the recorder of every other topic; say so loudly.
                self.failed_writes[topic] = self.failed_writes.get(topic, 0) + 1
                log_events(self.get_logger(), [self._faults.occurred(
                    topic, 'message not written',
                    f'message not written ({self.failed_writes[topic]} so far): {error}')])
        return write

    def _flush(self) -> None:
        try:
            self._bag.flush_if_due()
        except OSError as error:
            log_events(self.get_logger(), [self._faults.occurred(
                f'bag {self._bag.path}', 'cannot flush', f'cannot flush (retried): {error}')])
        log_events(self.get_logger(), self._faults.expire())

    def destroy_node(self) -> None:
        """Close the bag (metadata.yaml), then destroy the node."""
        self.close()
        super().destroy_node()

    def close(self) -> None:
        """Finish the bag (metadata.yaml) and say what it holds (once; later calls do nothing)."""
        if self._bag.closed:
            return
        self._bag.close()
        counts = ', '.join(f'{t}: {n}' for t, n in self._bag.counts.items()) or 'nothing'
        failed = ''.join(f', {t}: {n} NOT WRITTEN' for t, n in self.failed_writes.items())
        # Printed, not logged: after SIGINT the context (and with it rosout) is gone.
        print(f'recorder: bag {self._bag.path} closed: {counts}{failed}', flush=True)


def main(args: list[str] | None = None) -> None:
    """Run the recorder until SIGINT/SIGTERM; the bag is closed as the node is destroyed."""
    run(RecorderNode, args)
    # The bag is closed; the collection at interpreter exit would still scan the typestore's
    # thousands of classes (3-5 s after SIGINT on a loaded machine): out of its reach.
    gc.freeze()


if __name__ == '__main__':
    main()
