"""The generated messages: import, serialize, travel between nodes on their own contexts."""

from __future__ import annotations

import math

import numpy as np
import pytest
import rclpy
from rclpy.serialization import deserialize_message, serialize_message
from swarm_msgs.msg import (CommandArray, ControllerStatus, LinkStats, RobotCommand,
                            RobotStatus, RobotStatusArray, StateMatrix, TagDetection,
                            TagDetectionArray)
from swarm_msgs_py import commands, qos, state_matrix
from swarm_testing.ros import DISCOVERY_TIMEOUT_S, executor_for, ros_context, spin_until


def sample_states() -> state_matrix.SiteStates:
    rng = np.random.default_rng(3)
    n = 10
    return state_matrix.SiteStates.from_columns(
        site='ucla', seq=42, stamp_ns=1_700_000_000_123_456_789, frame_id='arena',
        ids=np.arange(n) + 100, x=rng.uniform(0, 2, n), y=rng.uniform(0, 1.5, n),
        vx=rng.normal(0, 0.1, n), vy=rng.normal(0, 0.1, n),
        theta=rng.uniform(-math.pi, math.pi, n), leader_id=100)


def test_every_message_imports_with_defaults():
    for message_type in (StateMatrix, RobotCommand, CommandArray, LinkStats, TagDetection,
                         TagDetectionArray, RobotStatus, RobotStatusArray, ControllerStatus):
        message = message_type()
        assert deserialize_message(serialize_message(message), message_type) == message
    assert StateMatrix.NO_LEADER == state_matrix.NO_LEADER == StateMatrix().leader_id


def test_state_matrix_serialization_round_trip():
    states = sample_states()
    message = state_matrix.to_msg(states)
    back = state_matrix.from_msg(deserialize_message(serialize_message(message), StateMatrix))
    assert (back.site, back.seq, back.stamp_ns, back.leader_id) == ('ucla', 42,
                                                                    states.stamp_ns, 100)
    np.testing.assert_array_equal(back.ids, states.ids)
    np.testing.assert_array_equal(back.positions, states.positions)
    np.testing.assert_array_equal(back.velocities, states.velocities)
    np.testing.assert_array_equal(back.theta, states.theta)


def test_command_array_round_trip_derives_speed_and_heading():
    site_commands = commands.SiteCommands(
        site='uc', stamp_ns=10, frame_id='arena', ids=np.array([4, 8], dtype=np.int32),
        velocities=np.array([[0.03, 0.04], [0.0, -0.1]]))
    message = commands.to_msg(site_commands)
    assert message.commands[0].speed == pytest.approx(0.05)
    assert message.commands[1].heading == pytest.approx(-math.pi / 2)
    back = commands.from_msg(deserialize_message(serialize_message(message), CommandArray))
    np.testing.assert_array_equal(back.ids, [4, 8])
    np.testing.assert_allclose(back.velocities, site_commands.velocities)


def test_link_stats_fields():
    stats = LinkStats(site='ucla', peer='uc', connected=True, sent=10, received=9, lost=1,
                      delay_p95=0.12, clock_offset=-0.003)
    back = deserialize_message(serialize_message(stats), LinkStats)
    assert (back.peer, back.lost, back.delay_p95) == ('uc', 1, pytest.approx(0.12))


def test_state_matrix_between_two_nodes_on_their_own_contexts(ros_domain):
    domain = ros_domain
    states = sample_states()
    received: list[StateMatrix] = []
    with ros_context(domain) as pub_context, ros_context(domain) as sub_context, \
            executor_for(pub_context) as pub_executor, \
            executor_for(sub_context) as sub_executor:
        pub_node = rclpy.create_node('state_talker', context=pub_context)
        sub_node = rclpy.create_node('state_listener', context=sub_context)
        try:
            topic = f'swarm_msgs_test_states_{domain}'
            publisher = pub_node.create_publisher(StateMatrix, topic, qos.STATE_QOS)
            sub_node.create_subscription(StateMatrix, topic, received.append, qos.STATE_QOS)
            pub_executor.add_node(pub_node)
            sub_executor.add_node(sub_node)
            spin_until(pub_executor, lambda: publisher.get_subscription_count() > 0,
                       DISCOVERY_TIMEOUT_S, 'the listener to match the talker')
            publisher.publish(state_matrix.to_msg(states))
            spin_until(sub_executor, lambda: len(received) > 0, DISCOVERY_TIMEOUT_S,
                       'a StateMatrix to arrive')
        finally:
            pub_node.destroy_node()
            sub_node.destroy_node()
    back = state_matrix.from_msg(received[0])
    np.testing.assert_array_equal(back.positions, states.positions)
    assert back.leader_id == 100
