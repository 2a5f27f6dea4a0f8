import os
import signal
import subprocess
import sys
import textwrap

import pytest
import rclpy
from rclpy.parameter import Parameter
from swarm_msgs_py.errors import ParameterError
from swarm_msgs_py.node_kit import declare, Param
from swarm_testing.ros import ros_context

TABLE = (
    Param('rate_hz', 50.0, 'rate, Hz', low=1.0, high=500.0),
    Param('count', 3, 'robots', low=1, high=10, live=True),
    Param('mode', 'fast', 'how', choices=('fast', 'slow')),
    Param('peers', Parameter.Type.STRING_ARRAY, 'peer sites'),
    Param('gains', [1.0, 2.0], 'gains'),
    Param('tls.enabled', True, 'TLS'),
)


def test_defaults_come_back_typed_and_descriptors_say_read_only_unless_live(ros_domain):
    with ros_context(ros_domain) as context:
        node = rclpy.create_node('kit', context=context)
        try:
            values = declare(node, TABLE)
            assert values.rate_hz == 50.0 and values['count'] == 3
            assert values.mode == 'fast' and values.peers == [] and values.gains == [1.0, 2.0]
            assert values['tls.enabled'] is True
            rate = node.describe_parameter('rate_hz')
            assert rate.read_only and rate.floating_point_range[0].to_value == 500.0
            count = node.describe_parameter('count')
            assert not count.read_only and count.integer_range[0].from_value == 1
            assert 'one of: fast, slow' in node.describe_parameter('mode').description
        finally:
            node.destroy_node()


@pytest.mark.parametrize('override, message', [
    (Parameter('rate_hz', value=0.5), r'rate_hz is out of its range \[1.0, 500.0\]'),
    (Parameter('count', value=11), r'count is out of its range \[1, 10\]'),
    (Parameter('mode', value='medium'), 'mode is .medium.; expected one of fast, slow'),
    (Parameter('rate_hz', value='fast'), 'rate_hz'),
])
def test_bad_overrides_raise_a_parameter_error_naming_the_parameter(ros_domain, override,
                                                                    message):
    with ros_context(ros_domain) as context:
        node = rclpy.create_node('kit', context=context, parameter_overrides=[override])
        try:
            with pytest.raises(ParameterError, match=message):
                declare(node, TABLE)
        finally:
            node.destroy_node()


def test_overrides_of_arrays_come_back_as_lists(ros_domain):
    with ros_context(ros_domain) as context:
        node = rclpy.create_node('kit', context=context, parameter_overrides=[
            Parameter('peers', value=['uc', 'eth']), Parameter('gains', value=[3.0])])
        try:
            values = declare(node, TABLE)
            assert values.peers == ['uc', 'eth'] and values.gains == [3.0]
        finally:
            node.destroy_node()


@pytest.mark.parametrize('param', [Param('x', 'a', 'x', low=0, high=1),
                                   Param('y', 1.0, 'y', low=0.0)])
def test_a_malformed_table_is_refused(param):
    with pytest.raises(ParameterError, match='parameter table'):
        param.descriptor()


PROGRAM = textwrap.dedent("""
    import sys

    import rclpy
    from rclpy.node import Node
    from std_msgs.msg import Bool
    from swarm_msgs_py.errors import SwarmnetError
    from swarm_msgs_py.node_kit import declare, Param, run

    class Failing(Node):
        def __init__(self):
            super().__init__('failing')
            declare(self, (Param('rate_hz', 50.0, 'rate', low=1.0, high=5.0),))

    class Broken(Node):
        def __init__(self):
            super().__init__('broken')
            raise SwarmnetError('the camera /dev/video7 is missing')

    class Interrupted(Node):
        def __init__(self):
            super().__init__('interrupted')
            # What a Ctrl-C does while the node is being built: rclpy's signal handler shuts
            # the context down at once, before Python's KeyboardInterrupt can be raised.
            rclpy.shutdown()
            self.create_subscription(Bool, 'after', lambda _: None, 1)

    run({'failing': Failing, 'broken': Broken, 'interrupted': Interrupted}[sys.argv[1]])
""")


@pytest.mark.parametrize('which, args, message', [
    ('failing', ['--ros-args', '-p', 'rate_hz:=9.0'], 'rate_hz is out of its range'),
    ('broken', [], 'the camera /dev/video7 is missing'),
])
def test_run_turns_a_start_up_error_into_one_log_line_and_status_1(ros_domain, tmp_path, which,
                                                                   args, message):
    script = tmp_path / 'node_program.py'
    script.write_text(PROGRAM)
    result = subprocess.run(
        [sys.executable, str(script), which, *args], capture_output=True, text=True, timeout=60,
        env={**os.environ, 'ROS_DOMAIN_ID': str(ros_domain), 'ROS_LOG_DIR': str(tmp_path)})
    assert result.returncode == 1, result.stderr
    assert message in result.stderr
    assert 'cannot start' in result.stderr
    assert 'Traceback' not in result.stderr


def test_run_ends_a_node_interrupted_while_being_built_as_one_interrupted_running(
        ros_domain, tmp_path):
    script = tmp_path / 'node_program.py'
    script.write_text(PROGRAM)
    result = subprocess.run(
        [sys.executable, str(script), 'interrupted'], capture_output=True, text=True,
        timeout=60,
        env={**os.environ, 'ROS_DOMAIN_ID': str(ros_domain), 'ROS_LOG_DIR': str(tmp_path)})
    assert result.returncode in (0, 130, -signal.SIGINT), result.stderr
    assert 'Traceback' not in result.stderr


def test_run_silences_only_rclpys_half_built_task_at_collection():
    # A Ctrl-C inside rclpy's Task.__init__ leaves a Task without _exception; collecting it
    # prints "Exception ignored in Future.__del__". run()'s hook drops exactly that case.
    script = textwrap.dedent("""
        import gc, sys
        from rclpy.task import Task
        from swarm_msgs_py.node_kit import quiet_half_built_tasks
        sys.unraisablehook = quiet_half_built_tasks
        half_built = Task.__new__(Task)
        del half_built
        gc.collect()

        class Other:
            def __del__(self):
                raise ValueError('other')
        other = Other()
        del other
        gc.collect()
    """)
    result = subprocess.run([sys.executable, '-c', script], capture_output=True, text=True,
                            timeout=60)
    assert result.returncode == 0, result.stderr
    assert 'Future.__del__' not in result.stderr and '_exception' not in result.stderr
    assert 'ValueError: other' in result.stderr  # every other case still printed
