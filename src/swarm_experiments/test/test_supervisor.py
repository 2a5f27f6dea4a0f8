"""Child processes are always stopped: SIGINT first, then SIGTERM, then SIGKILL, whole groups."""

import os
import signal
import sys

import pytest
from swarm_experiments.errors import SupervisorError
from swarm_experiments.supervisor import (describe_exit, ProcessSpec, stop_processes,
                                          Supervisor, tail)
from swarm_testing.waiting import wait_for

# A child that writes its pid (and its own child's) and then waits; which signals it
# ignores is chosen per test.
CHILD = """
import os, signal, subprocess, sys, time
for name in sys.argv[1].split(',') if sys.argv[1] else []:
    signal.signal(getattr(signal, name), signal.SIG_IGN)
grandchild = subprocess.Popen([sys.executable, '-c', 'import time; time.sleep(60)'])
print(os.getpid(), grandchild.pid, flush=True)
time.sleep(60)
"""


def alive(pid):
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    # A zombie still answers kill(0); it has exited for our purpose.
    with open(f'/proc/{pid}/stat') as stat:
        return stat.read().split()[2] != 'Z'


def wait_pids(child, timeout_s=30.0):
    """Wait until ``child`` printed its pid and its own child's; return both."""
    wait_for(lambda: len(child.log_path.read_text().split()) >= 2, timeout_s,
             f'{child.spec.name} to report its pids')
    pid, grandchild = child.log_path.read_text().split()[:2]
    return int(pid), int(grandchild)


# Grace per signal: generous where the child is to stop on it (a loaded machine may take a
# while), short where it ignores it (waiting longer would show nothing).
@pytest.mark.parametrize('ignored, expected, grace_s', [
    ('', signal.SIGINT, (30.0, 30.0)),
    ('SIGINT', signal.SIGTERM, (0.5, 30.0)),
    ('SIGINT,SIGTERM', signal.SIGKILL, (0.5, 0.5))])
def test_stop_escalates_and_takes_the_whole_group(tmp_path, ignored, expected, grace_s):
    supervisor = Supervisor(tmp_path)
    child = supervisor.start(ProcessSpec('site/node', (sys.executable, '-c', CHILD, ignored)))
    pid, grandchild = wait_pids(child)
    used = stop_processes([child.process], sigint_s=grace_s[0], sigterm_s=grace_s[1])
    assert used == [int(expected)]
    assert not child.running
    wait_for(lambda: not alive(grandchild), 10.0, 'the grandchild to go with its group')
    supervisor.stop()


def test_exit_of_the_context_stops_every_child_even_on_error(tmp_path):
    pids = []
    with pytest.raises(RuntimeError, match='boom'):
        with Supervisor(tmp_path) as supervisor:
            for name in ('a', 'b'):
                child = supervisor.start(
                    ProcessSpec(name, (sys.executable, '-c', CHILD, '')))
                pids.extend(wait_pids(child))
            raise RuntimeError('boom')
    wait_for(lambda: not any(alive(p) for p in pids), 10.0, 'every child and grandchild to go')


def test_a_dead_child_is_named_with_how_it_ended_and_its_last_log_lines(tmp_path):
    with Supervisor(tmp_path) as supervisor:
        child = supervisor.start(ProcessSpec('uc/bridge', (
            sys.executable, '-c',
            'for k in range(1, 31): print(f"line {k}")\n'
            'print("cannot bind port 7447")\n'
            'exit(3)')))
        child.process.wait(timeout=30)
        with pytest.raises(SupervisorError) as caught:
            supervisor.check_alive()
    lines = str(caught.value).splitlines()
    assert lines[0] == f'uc/bridge exited with status 3; last 20 lines of {child.log_path}:'
    assert lines[1:] == [f'    line {k}' for k in range(12, 31)] + ['    cannot bind port 7447']


def test_a_killed_child_is_named_with_its_signal(tmp_path):
    with Supervisor(tmp_path) as supervisor:
        quiet = supervisor.start(ProcessSpec('ucla/leader', (
            sys.executable, '-c', 'import os, signal; os.kill(os.getpid(), signal.SIGSEGV)')))
        quiet.process.wait(timeout=30)
        with pytest.raises(SupervisorError) as caught:
            supervisor.check_alive()
    assert str(caught.value) == \
        f'ucla/leader was killed by SIGSEGV; its log {quiet.log_path} is empty'
    assert describe_exit(-200) == 'was killed by signal 200'
    assert tail(tmp_path / 'missing.log') == []


def test_start_errors_are_named(tmp_path):
    with Supervisor(tmp_path) as supervisor:
        with pytest.raises(SupervisorError, match='cannot start x'):
            supervisor.start(ProcessSpec('x', ('/nonexistent/program',)))
        supervisor.start(ProcessSpec('y', (sys.executable, '-c', 'pass')))
        with pytest.raises(SupervisorError, match='already started'):
            supervisor.start(ProcessSpec('y', (sys.executable, '-c', 'pass')))
