"""The nodes' mains: a start-up error is one log line naming it and exit status 1."""

import os
import pathlib
import re
import subprocess
import sys

import pytest

PACKAGE = pathlib.Path(__file__).resolve().parents[1]


@pytest.mark.parametrize(('module', 'arguments', 'message'), [
    ('swarm_control.controller_node', ['arena_margin_m:=2.0'], 'leaves no room'),
    ('swarm_control.controller_node', ['rate_hz:=0.5'], 'rate_hz is out of its range'),
    ('swarm_control.leader_node', ['path:=spiral'], 'path is .spiral.; expected one of'),
    ('swarm_control.safety_filter_node', ['arena_min:=[2.0, 0.0]', 'arena_max:=[1.0, 3.0]'],
     'must be below arena_max'),
])
def test_a_start_up_error_ends_in_one_log_line_and_status_1(ros_domain, tmp_path, module,
                                                            arguments, message):
    parameters = [item for argument in arguments for item in ('-p', argument)]
    result = subprocess.run(
        [sys.executable, '-m', module, '--ros-args', *parameters], cwd=PACKAGE,
        capture_output=True, text=True, timeout=120,
        env={**os.environ, 'ROS_DOMAIN_ID': str(ros_domain), 'ROS_LOG_DIR': str(tmp_path)})
    assert result.returncode == 1, result.stderr
    assert 'cannot start' in result.stderr
    assert re.search(message, result.stderr), result.stderr
    assert 'Traceback' not in result.stderr
