"""Every executable of every package that runs until stopped exits cleanly on SIGINT (issue 17).

Each is started as installed (``lib/<package>/<executable>``), waited for until it says it is
up, sent SIGINT, and must exit with status 0 (a fake device: 0 or -SIGINT's 130), no traceback,
within a generous deadline; the 2 s figure is measured by bench/bench_fault_injection.py.
The list of executables is read from the install, so a new one fails here until it is named.
"""

from __future__ import annotations

import contextlib
import os
import pathlib
import re
import select
import signal
import subprocess
import time

from ament_index_python.packages import get_package_prefix
import pytest

PACKAGES = ('overhead_tracker', 'swarm_bridge', 'swarm_control', 'swarm_experiments',
            'swarm_testing', 'swarm_viz', 'testbed_drivers')
READY_TIMEOUT_S = 60.0  # start-up of a Python node on a loaded 2-core CI runner
STOP_DEADLINE_S = 10.0  # generous: catches a hang; the 2 s target is the benchmark's

# Executable: (arguments, what it prints once up). {tmp} is the test's own folder.
NODES = {
    'controller': ('--ros-args', r'controller of site'),
    'leader': ('--ros-args', r'leader \w+/\d+'),
    'safety_filter': ('--ros-args', r'safety filter of site'),
    'bridge': ('--ros-args -p site:=ucla -p tls.enabled:=false -p listen_host:=127.0.0.1 '
               '-p listen_port:=0 -p peers:=[uc]', r'listening on'),
    'state_source': ('--ros-args', r'state source of site'),
    'tracker': ('--ros-args -p camera.top.source:=synthetic', r'tracking site'),
    'recorder': ('--ros-args -p bag_path:={tmp}/bag', r'bag open:'),
    'live_view': ('--ros-args -p sites:=[ucla] -p port:=0', r'serving .* to Foxglove'),
    'driver': ('--ros-args', r'driver fake for site'),
    'fleet_sim': ('--ros-args', r'fleet_sim of site'),
    'fake_microcar': ('', r'on port'),
    'fake_player': ('', r'at 127\.0\.0\.1:\d+'),
    'router': ('--plain --listen tcp/127.0.0.1:0', r'router \w+ listening on'),
}
# Commands that end by themselves, and supervisors whose stop is tested where they live.
NOT_HERE = {
    'track', 'calibrate', 'calibrate_intrinsics', 'make_certs', 'simulate', 'analyze',
    'reindex', 'live_view_layout',
    'experiment',  # test_experiment.py: SIGINT stops the run and every child
    'site',  # test_site_script.py: SIGINT stops the site's nodes
    'impair',  # swarm_testing test_impair.py: needs network namespaces (root)
}


def installed_executables() -> dict[str, pathlib.Path]:
    """Return every executable of the project's packages, by name."""
    found = {}
    for package in PACKAGES:
        folder = pathlib.Path(get_package_prefix(package)) / 'lib' / package
        for path in sorted(folder.iterdir()):
            if path.is_file() and os.access(path, os.X_OK):
                found[path.name] = path
    return found


class Started:
    """One executable, its combined output read with deadlines."""

    def __init__(self, path: pathlib.Path, arguments: list[str], env: dict[str, str]) -> None:
        self.process = subprocess.Popen([str(path), *arguments], env=env,
                                        stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
        self.output = ''

    def read(self, until: float) -> bool:
        """Read what is there until ``until`` (monotonic); return False at end of output."""
        stdout = self.process.stdout.fileno()
        readable, _, _ = select.select([stdout], [], [], max(0.0, until - time.monotonic()))
        if not readable:
            return True
        chunk = os.read(stdout, 65536)
        self.output += chunk.decode(errors='replace')
        return bool(chunk)

    def wait_ready(self, pattern: str, timeout_s: float) -> None:
        deadline = time.monotonic() + timeout_s
        while not re.search(pattern, self.output):
            if time.monotonic() > deadline or not self.read(deadline):
                raise AssertionError(f'not up (no {pattern!r}):\n{self.output}')

    def interrupt(self, timeout_s: float) -> float:
        """Send SIGINT; return the time it took to exit (inf: it did not, then killed)."""
        sent = time.monotonic()
        self.process.send_signal(signal.SIGINT)
        deadline = sent + timeout_s
        while self.process.poll() is None and time.monotonic() < deadline:
            if not self.read(min(deadline, time.monotonic() + 0.05)):
                with contextlib.suppress(subprocess.TimeoutExpired):  # Killed below.
                    self.process.wait(max(0.0, deadline - time.monotonic()))
        took = time.monotonic() - sent if self.process.poll() is not None else float('inf')
        if self.process.poll() is None:
            self.process.kill()
            self.process.wait(5.0)
        while self.read(time.monotonic()):
            pass
        self.process.stdout.close()
        return took


def test_every_executable_is_either_a_node_stopped_here_or_named_as_tested_elsewhere():
    assert sorted(installed_executables()) == sorted(set(NODES) | NOT_HERE)


@pytest.mark.parametrize('name', sorted(NODES))
def test_a_node_stops_cleanly_on_sigint(name, ros_domain, tmp_path):
    arguments, ready = NODES[name]
    env = {**os.environ, 'ROS_DOMAIN_ID': str(ros_domain), 'ROS_LOG_DIR': str(tmp_path),
           'MPLBACKEND': 'Agg'}
    node = Started(installed_executables()[name], arguments.format(tmp=tmp_path).split(), env)
    try:
        node.wait_ready(ready, READY_TIMEOUT_S)
    finally:
        took = node.interrupt(STOP_DEADLINE_S)
    assert took < STOP_DEADLINE_S, f'{name} did not stop:\n{node.output}'
    assert node.process.returncode in (0, -signal.SIGINT, 130), node.output
    assert 'Traceback' not in node.output, node.output
