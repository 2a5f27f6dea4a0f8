"""Yielding the CPU: every thread of the process gets the niceness, later ones inherit it."""

from __future__ import annotations

import json
import os
import pathlib
import subprocess
import sys

import pytest
from swarm_viz.errors import VizError
from swarm_viz.niceness import yield_cpu

PACKAGE_ROOT = pathlib.Path(__file__).resolve().parents[1]
PROGRAM = """
import json, os, pathlib, threading
from swarm_viz.niceness import yield_cpu

def tasks():
    return [int(t.name) for t in pathlib.Path('/proc/self/task').iterdir()]

release, started, ids = threading.Event(), threading.Semaphore(0), []
def wait():
    ids.append(threading.get_native_id())
    started.release()
    release.wait()

early = threading.Thread(target=wait)
early.start()
before = tasks()
changed = yield_cpu(7)
late = threading.Thread(target=wait)
late.start()
assert started.acquire(timeout=30) and started.acquire(timeout=30)
print(json.dumps({'before': len(before), 'changed': changed,
                  'niceness': sorted({os.getpriority(os.PRIO_PROCESS, t) for t in tasks()}),
                  'late': os.getpriority(os.PRIO_PROCESS, ids[1]), 'again': yield_cpu(3)}))
release.set()
"""


def test_every_thread_before_and_after_gets_the_niceness_and_none_is_lowered():
    if os.getpriority(os.PRIO_PROCESS, 0) > 3:
        pytest.skip('this process already runs above niceness 3')
    python_path = os.pathsep.join([str(PACKAGE_ROOT), os.environ.get('PYTHONPATH', '')])
    result = subprocess.run([sys.executable, '-c', PROGRAM], capture_output=True, text=True,
                            timeout=60, env={**os.environ, 'PYTHONPATH': python_path})
    assert result.returncode == 0, result.stderr
    found = json.loads(result.stdout)
    assert found['changed'] == found['before'] >= 2  # the main thread, the early one, ...
    assert found['niceness'] == [7]
    assert found['late'] == 7  # started afterwards: inherited
    assert found['again'] == 0  # 3 is below 7: no thread is lowered


def test_a_niceness_out_of_range_is_refused():
    with pytest.raises(VizError, match='niceness must be 0..19, got 20'):
        yield_cpu(20)
