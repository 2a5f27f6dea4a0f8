"""Two sites on two "hosts": network namespaces joined by an impaired TUN relay.

Each namespace runs a bridge and a state source as separate processes on its own ROS domain.
Used by the namespace tests and by bench/bench_bridge_latency.py. Needs root.
"""

from __future__ import annotations

import os
import pathlib
import signal
import subprocess
import sys

from swarm_bridge.certs import make_certs
from swarm_msgs_py.link_log import DelayRecord, link_log_name, read_link_log
from swarm_testing.impair import Impairment, NetnsPair, TunRelay

PACKAGE_ROOT = pathlib.Path(__file__).resolve().parents[1]
PORT = 9540


class NetnsSites:
    """Sites ``ucla`` (client, namespace a) and ``uc`` (server, namespace b)."""

    def __init__(self, workdir: pathlib.Path, domains: tuple[int, int],
                 impairment: Impairment, robots: int = 10, rate_hz: float = 50.0) -> None:
        """Prepare; ``start`` sets everything up, ``stop`` tears it all down."""
        self.workdir = workdir
        self.domains = domains
        self.impairment = impairment
        self.robots = robots
        self.rate_hz = rate_hz
        self.pair = NetnsPair()
        self.relay: TunRelay | None = None
        self.processes: list[tuple[str, subprocess.Popen[bytes]]] = []
        self.log_dirs = {'ucla': workdir / 'logs_ucla', 'uc': workdir / 'logs_uc'}

    def start(self) -> NetnsSites:
        """Make namespaces, relay, certificates; start both bridges and sources."""
        self.pair.create()
        self.relay = TunRelay(self.pair.ns_a, self.pair.ns_b, impairment=self.impairment,
                              seed=6).start()
        files = make_certs(self.workdir / 'certs', ['ucla', 'uc'])
        sites = (
            ('ucla', self.pair.ns_a, self.domains[0], 'client',
             f"['uc@{self.relay.addr_b}:{PORT}']"),
            ('uc', self.pair.ns_b, self.domains[1], 'server', "['ucla']"))
        for site, namespace, domain, role, peers in sites:
            params = self.workdir / f'{site}.yaml'
            params.write_text(
                '/**:\n  ros__parameters:\n'
                f'    site: {site}\n    role: {role}\n    peers: {peers}\n'
                f'    listen_host: 0.0.0.0\n    listen_port: {PORT}\n'
                f'    tls:\n      ca: {files[site].ca}\n      cert: {files[site].cert}\n'
                f'      key: {files[site].key}\n'
                f'    log_dir: {self.log_dirs[site]}\n    stats_period_s: 1.0\n'
                f'    robots: {self.robots}\n    rate_hz: {self.rate_hz}\n')
            env = dict(os.environ, ROS_DOMAIN_ID=str(domain),
                       ROS_LOG_DIR=str(self.workdir / 'ros_log'),
                       PYTHONPATH=f'{PACKAGE_ROOT}:{os.environ.get("PYTHONPATH", "")}',
                       PYTHONUNBUFFERED='1')
            for module in ('bridge_node', 'state_source'):
                log = open(self.workdir / f'{site}_{module}.log', 'wb')
                command = [*self.pair.exec_prefix(namespace), sys.executable, '-m',
                           f'swarm_bridge.{module}', '--ros-args', '--params-file', str(params)]
                process = subprocess.Popen(command, env=env, stdout=log,
                                           stderr=subprocess.STDOUT)
                log.close()
                self.processes.append((f'{site}_{module}', process))
        return self

    def stop(self) -> None:
        """Stop processes (SIGINT, then SIGKILL), the relay and the namespaces."""
        for _, process in self.processes:
            if process.poll() is None:
                process.send_signal(signal.SIGINT)
        for _, process in self.processes:
            try:
                process.wait(timeout=10)
            except subprocess.TimeoutExpired:
                process.kill()
                process.wait(timeout=10)
        if self.relay is not None:
            self.relay.stop()
        self.pair.delete()

    def check_alive(self) -> None:
        """Raise RuntimeError with its log if a process died."""
        for name, process in self.processes:
            if process.poll() is not None:
                log = (self.workdir / f'{name}.log').read_text(errors='replace')
                raise RuntimeError(f'{name} exited with {process.returncode}:\n{log[-3000:]}')

    def records(self, site: str, peer: str) -> list[DelayRecord]:
        """Rows of ``site``'s CSV log of the link from ``peer`` (flushed every 0.1 s)."""
        path = self.log_dirs[site] / link_log_name(site, peer)
        # The bridge creates the file before its first flush writes the header.
        if not path.exists() or path.stat().st_size == 0:
            return []
        return read_link_log(path)

    def log_text(self, name: str) -> str:
        """Output of one process so far (``uc_bridge_node``, ``ucla_state_source``...)."""
        return (self.workdir / f'{name}.log').read_text(errors='replace')
