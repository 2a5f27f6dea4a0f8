"""state_source: valid matrices of its site, seq counting up; bad parameters named."""

from __future__ import annotations

import pytest
from rclpy.node import Node
from rclpy.parameter import Parameter
from swarm_bridge.state_source import StateSource
from swarm_msgs.msg import StateMatrix
from swarm_msgs_py.errors import ParameterError
from swarm_msgs_py.qos import STATE_QOS
from swarm_msgs_py.state_matrix import from_msg
from swarm_testing.ros import DISCOVERY_TIMEOUT_S, executor_for, ros_context, spin_until


def test_publishes_valid_matrices_of_its_site_seq_counting_up(ros_domain):
    received: list[StateMatrix] = []
    with ros_context(ros_domain) as context, executor_for(context) as executor:
        sink = Node('sink', context=context)
        sink.create_subscription(StateMatrix, 'states', received.append, STATE_QOS)
        source = StateSource(context=context, parameter_overrides=[
            Parameter('site', value='ucla'), Parameter('robots', value=3),
            Parameter('rate_hz', value=100.0)])
        try:
            executor.add_node(sink)
            executor.add_node(source)
            spin_until(executor, lambda: len(received) >= 5, DISCOVERY_TIMEOUT_S,
                       'five matrices')
        finally:
            source.destroy_node()
            sink.destroy_node()
    seqs = [msg.seq for msg in received]
    assert seqs == list(range(seqs[0], seqs[0] + len(seqs)))
    states = [from_msg(msg) for msg in received]  # Raises if a matrix is malformed.
    assert {(s.site, len(s.ids)) for s in states} == {('ucla', 3)}


@pytest.mark.parametrize('name, value', [('robots', -1), ('rate_hz', 0.0)])
def test_out_of_range_parameters_stop_the_start_naming_them(ros_domain, name, value):
    with ros_context(ros_domain) as context:
        with pytest.raises(ParameterError, match=name):
            StateSource(context=context, parameter_overrides=[Parameter(name, value=value)])
