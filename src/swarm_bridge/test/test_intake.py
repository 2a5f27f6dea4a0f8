"""RawSubscriptionThread: messages on its own thread, never the executor; failures raise."""

from __future__ import annotations

import contextlib
import threading
import time

import pytest
from rclpy.node import Node
from rclpy.serialization import deserialize_message
from states import make_states
from swarm_bridge.errors import IntakeError
from swarm_bridge.intake import RawSubscriptionThread
from swarm_msgs.msg import StateMatrix
from swarm_msgs_py.qos import STATE_QOS
from swarm_msgs_py.state_matrix import to_msg
from swarm_testing.ros import DISCOVERY_TIMEOUT_S, executor_for, ros_context, spin_until


@contextlib.contextmanager
def intake_graph(domain, callback, start=True):
    """Yield an executor, a ``states`` publisher and an intake (started) on ``domain``."""
    with ros_context(domain) as context, executor_for(context) as executor:
        node = Node('bridge', context=context)
        source = Node('source', context=context)
        intake = RawSubscriptionThread(node, StateMatrix, 'states', STATE_QOS, callback,
                                       'test-intake')
        if start:
            intake.start()
        try:
            executor.add_node(node)
            executor.add_node(source)
            yield executor, source.create_publisher(StateMatrix, 'states', STATE_QOS), intake
        finally:
            intake.stop()
            node.destroy_node()
            source.destroy_node()


def publish_until(executor, publisher, received, count, seconds):
    """Publish matrices seq 0, 1, ... until ``count`` have arrived (or fail at the deadline)."""
    seq = 0
    deadline = time.monotonic() + seconds
    while len(received) < count:
        assert time.monotonic() < deadline, f'{len(received)} of {count} matrices arrived'
        publisher.publish(to_msg(make_states(seq=seq)))
        seq += 1
        executor.spin_once(timeout_sec=0.02)


def test_messages_arrive_on_the_intake_thread_only(ros_domain):
    calls = []

    def record(data, info):
        calls.append((threading.current_thread(), deserialize_message(data, StateMatrix),
                      info))

    with intake_graph(ros_domain, record) as (executor, publisher, intake):
        publish_until(executor, publisher, calls, 5, DISCOVERY_TIMEOUT_S + 5)
        assert {thread for thread, _, _ in calls} == {intake.thread}
        assert all(msg.site == 'ucla' for _, msg, _ in calls)
        assert all(info['source_timestamp'] > 0 for _, _, info in calls)
        seqs = [msg.seq for _, msg, _ in calls]
        assert seqs == sorted(seqs)
        assert intake.stop(timeout_s=2.0)
        stopped_at = len(calls)
        for seq in range(1000, 1010):
            publisher.publish(to_msg(make_states(seq=seq)))
            executor.spin_once(timeout_sec=0.01)
        assert len(calls) == stopped_at  # Neither the stopped thread nor the executor.


def test_a_failing_callback_raises_in_the_executor(ros_domain):
    def fail(data, info):
        raise ValueError('bad callback')

    with intake_graph(ros_domain, fail) as (executor, publisher, intake):
        with pytest.raises(IntakeError, match='intake thread of /states failed: '
                                              "ValueError\\('bad callback'\\)") as caught:
            deadline = time.monotonic() + DISCOVERY_TIMEOUT_S + 5
            while time.monotonic() < deadline:
                publisher.publish(to_msg(make_states()))
                executor.spin_once(timeout_sec=0.05)
        assert isinstance(caught.value.__cause__, ValueError)
        spin_until(executor, lambda: not intake.thread.is_alive(), 2.0, 'the thread ended')


def test_nothing_is_taken_before_start_and_what_waited_comes_first(ros_domain):
    calls = []

    def record(data, info):
        calls.append(deserialize_message(data, StateMatrix).seq)

    with intake_graph(ros_domain, record, start=False) as (executor, publisher, intake):
        spin_until(executor, lambda: publisher.get_subscription_count() == 1,
                   DISCOVERY_TIMEOUT_S, 'the intake subscribed')
        for seq in range(5):
            publisher.publish(to_msg(make_states(seq=seq)))
            executor.spin_once(timeout_sec=0.01)
        assert calls == []  # Neither a thread nor the executor took them.
        intake.start()
        spin_until(executor, lambda: len(calls) >= 5, 5, 'the five that waited')
        assert calls == [0, 1, 2, 3, 4]
