"""Child processes are always stopped: SIGINT first, then SIGTERM, then SIGKILL, whole groups."""

import os
import signal
import sys
import time

import pytest
from swarm_experiments.supervisor import (ProcessSpec, stop_processes, Supervisor,
                                          SupervisorError)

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


def wait_pids(child, timeout_s=10.0):
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        text = child.log_path.read_text().split()
        if len(text) >= 2:
            return int(text[0]), int(text[1])
        time.sleep(0.02)
    raise TimeoutError(f'{child.spec.name} never reported its pids')


@pytest.mark.parametrize('ignored, expected', [
    ('', signal.SIGINT), ('SIGINT', signal.SIGTERM), ('SIGINT,SIGTERM', signal.SIGKILL)])
def test_stop_escalates_and_takes_the_whole_group(tmp_path, ignored, expected):
    supervisor = Supervisor(tmp_path)
    child = supervisor.start(ProcessSpec('site/node', (sys.executable, '-c', CHILD, ignored)))
    pid, grandchild = wait_pids(child)
    used = stop_processes([child.process], sigint_s=1.0, sigterm_s=1.0)
    assert used == [int(expected)]
    assert not child.running
    deadline = time.monotonic() + 5.0
    while alive(grandchild) and time.monotonic() < deadline:
        time.sleep(0.02)
    assert not alive(grandchild), 'the grandchild outlived its process group'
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
    deadline = time.monotonic() + 5.0
    while any(alive(p) for p in pids) and time.monotonic() < deadline:
        time.sleep(0.02)
    assert not any(alive(p) for p in pids)


def test_a_dead_child_is_reported_with_its_log(tmp_path):
    with Supervisor(tmp_path) as supervisor:
        child = supervisor.start(ProcessSpec(
            'uc/bridge', (sys.executable, '-c', 'print("cannot bind port 7447"); exit(3)')))
        child.process.wait(timeout=10)
        with pytest.raises(SupervisorError, match=r'uc/bridge exited with 3 .*cannot bind'):
            supervisor.check_alive()


def test_start_errors_are_named(tmp_path):
    with Supervisor(tmp_path) as supervisor:
        with pytest.raises(SupervisorError, match='cannot start x'):
            supervisor.start(ProcessSpec('x', ('/nonexistent/program',)))
        supervisor.start(ProcessSpec('y', (sys.executable, '-c', 'pass')))
        with pytest.raises(SupervisorError, match='already started'):
            supervisor.start(ProcessSpec('y', (sys.executable, '-c', 'pass')))
