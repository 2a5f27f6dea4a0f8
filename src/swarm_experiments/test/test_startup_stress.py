"""Issue 18: experiment 2's site graphs start cleanly while their sources already stream fast.

Each site's state source (fleet_sim, at 10 times its configured rate) runs throughout; the
rest of both sites' graphs (recorder, controller, leader, bridge: what the runner starts) is
brought up and torn down on a machine loaded by one busy loop per core (once here; the bench's
50 consecutive starts, ``bench/bench_experiment_starts.py``, repeat it). A round
ends once every node of it is up and working (each has published, the recorder subscribed,
matrices crossed the bridge both ways). A node whose threads or callbacks can run before it
is built dies here, or logs a traceback. One run serves two tests: nothing may die or log a
traceback while coming up and running (issue 18), nor while being stopped.
"""

import contextlib
import dataclasses
import os
import subprocess
import sys

from geometry_msgs.msg import PoseStamped
import pytest
from rclpy.node import Node
from swarm_experiments.bringup import run_once_steps, start_nodes
from swarm_experiments.errors import SupervisorError
from swarm_experiments.plan import site_plan
from swarm_experiments.sites import experiment_sites, free_tcp_port
from swarm_experiments.supervisor import Supervisor
from swarm_msgs.msg import ControllerStatus, LinkStats, StateMatrix
from swarm_msgs_py.link_log import read_link_log
from swarm_msgs_py.qos import STATE_QOS, STATUS_QOS
from swarm_testing.domains import DomainLease
from swarm_testing.ros import DISCOVERY_TIMEOUT_S, executor_for, ros_context, spin_until

pytestmark = pytest.mark.integration

ROUNDS = 1  # about 25 s here under the load; repeated starts belong to the bench
SOURCE_RATE_HZ = 200.0
# Generous: only a hang (a graph that never delivers) runs into it.
ROUND_TIMEOUT_S = 60.0


@contextlib.contextmanager
def busy_loops():
    """One busy-looping process per core this process may run on; killed on the way out."""
    loops = [subprocess.Popen([sys.executable, '-c', 'while True: pass'])
             for _ in range(len(os.sched_getaffinity(0)))]
    try:
        yield
    finally:
        for loop in loops:
            loop.kill()
        for loop in loops:
            loop.wait(timeout=30)


class Watcher(Node):
    """What one site's nodes of this round have published (a new one each round)."""

    def __init__(self, site, context, round_number):
        super().__init__(f'test_watcher_{site}_{round_number}', namespace=f'/{site}',
                         context=context)
        self.site = site
        self.seen = set()
        for msg_type, topic, qos in ((StateMatrix, 'states', STATE_QOS),
                                     (ControllerStatus, 'controller/status', STATUS_QOS),
                                     (PoseStamped, 'leader/reference', STATE_QOS),
                                     (LinkStats, 'bridge/link_stats', STATUS_QOS)):
            self.create_subscription(msg_type, topic,
                                     lambda _, topic=topic: self.seen.add(topic), qos)

    def waiting_for(self, leader):
        """Return what of this site is not up yet: topics unseen, the recorder unsubscribed."""
        wanted = {'controller/status', 'bridge/link_stats'} | ({'leader/reference'} if leader
                                                               else set())
        missing = sorted(wanted - self.seen)
        if not any(info.node_name == 'recorder'
                   for info in self.get_subscriptions_info_by_topic(f'/{self.site}/states')):
            missing.append('the recorder')
        return missing


def delivered(links_dir):
    """Whether each site's bridge has logged a matrix received from the other."""
    paths = [links_dir / 'link_uc_from_ucla.csv', links_dir / 'link_ucla_from_uc.csv']
    return all(path.exists() and read_link_log(path) for path in paths)


def log_sizes(log_dir):
    """Bytes in each process log under ``log_dir`` now (where stopping begins)."""
    return {path: path.stat().st_size for path in log_dir.glob('*.log')}


@pytest.fixture(scope='module')
def stress_run(tmp_path_factory):
    """Run the rounds once; return what failed (or None) and each log's size at its stop."""
    tmp_path = tmp_path_factory.mktemp('stress')
    certs = tmp_path / 'certs'
    stopped_at = {}
    failure = None
    # Module-scoped (one run, two tests): the lease behind the ros_domains fixture.
    with DomainLease(2) as lease:
        base = lease.ids[0] - 1
        with ros_context(base + 1) as ucla_context, ros_context(base + 2) as uc_context, \
                executor_for(ucla_context) as ucla_executor, \
                executor_for(uc_context) as uc_executor, \
                Supervisor(tmp_path / 'sources' / 'logs') as sources:
            contexts = {'ucla': ucla_context, 'uc': uc_context}
            executors = {'ucla': ucla_executor, 'uc': uc_executor}
            start_sources(tmp_path / 'sources', base, certs, sources, contexts, executors)
            try:
                with busy_loops():
                    for round_number in range(ROUNDS):
                        stopped_at.update(run_round(
                            tmp_path / f'round{round_number}', round_number, base, certs,
                            sources, contexts, executors))
                sources.check_alive()
            except (SupervisorError, TimeoutError) as error:
                failure = str(error)
            stopped_at.update(log_sizes(sources.log_dir))
    return {'failure': failure, 'stopped_at': stopped_at, 'logs': sorted(
        tmp_path.rglob('logs/*.log'))}


def start_sources(run_dir, base, certs, sources, contexts, executors):
    """Start both sites' fleet_sims at SOURCE_RATE_HZ; return once both publish."""
    watchers = {name: Watcher(name, context, 'sources') for name, context in contexts.items()}
    for plan in [site_plan(site, run_dir, certs)
                 for site in experiment_sites('2', base, free_tcp_port())]:
        plan.prepare()
        executors[plan.site.name].add_node(watchers[plan.site.name])
        (fleet_sim,) = [s for s in plan.steps if s.name.endswith('/fleet_sim')]
        sources.start(dataclasses.replace(
            fleet_sim, argv=fleet_sim.argv + ('-p', f'rate_hz:={SOURCE_RATE_HZ}')).process())
    try:
        spin_until(list(executors.values()), lambda: sources.check_alive() or all(
            'states' in w.seen for w in watchers.values()), DISCOVERY_TIMEOUT_S + 30.0,
            'both fleet_sims to publish')
    finally:
        for name, watcher in watchers.items():
            executors[name].remove_node(watcher)
            watcher.destroy_node()


def run_round(run_dir, round_number, base, certs, sources, contexts, executors):
    """Bring both graphs up (not their sources), wait until every node works, stop them.

    Returns each log's size when stopping began; raises SupervisorError if a node died and
    TimeoutError if the graphs never all came up.
    """
    plans = []
    for site in experiment_sites('2', base, free_tcp_port()):
        plan = site_plan(site, run_dir, certs)
        plan.prepare()
        plans.append(dataclasses.replace(plan, steps=tuple(
            s for s in plan.steps if not s.name.endswith('/fleet_sim'))))
    watchers = {name: Watcher(name, context, round_number) for name, context in contexts.items()}
    for name, watcher in watchers.items():
        executors[name].add_node(watcher)
    run_once_steps(plans)
    try:
        with Supervisor(run_dir / 'logs') as graph:
            start_nodes(graph, plans)

            def waiting():
                graph.check_alive()
                sources.check_alive()
                missing = {name: w.waiting_for(leader=name == 'ucla')
                           for name, w in watchers.items()}
                if not delivered(run_dir / 'links'):
                    missing['bridges'] = ['a matrix across the bridge each way']
                return {name: what for name, what in missing.items() if what}
            try:
                spin_until(list(executors.values()), lambda: not waiting(), ROUND_TIMEOUT_S,
                           f'round {round_number}: every node up')
            except TimeoutError as error:
                raise TimeoutError(f'{error}; still waiting for {waiting()} '
                                   f'(logs in {run_dir / "logs"})') from None
            graph.check_alive()
            sizes = log_sizes(graph.log_dir)
            graph.stop()
            return sizes
    finally:
        for name, watcher in watchers.items():
            executors[name].remove_node(watcher)
            watcher.destroy_node()


def tracebacks(logs, part):
    """Return each log whose ``part(path, text)`` holds a traceback, with its last lines."""
    found = {}
    for path in logs:
        text = part(path, path.read_bytes().decode(errors='replace'))
        if 'Traceback' in text:
            lines = [line for line in text.splitlines() if line.strip()]
            found[str(path)] = '\n'.join(lines[-20:])
    return '\n\n'.join(f'{path}:\n{text}' for path, text in found.items())


def test_no_node_dies_or_logs_a_traceback_while_the_graphs_come_up(stress_run):
    assert stress_run['failure'] is None, stress_run['failure']
    stopped_at = stress_run['stopped_at']
    found = tracebacks(stress_run['logs'],
                       lambda path, text: text[:stopped_at.get(path, len(text))])
    assert not found, f'tracebacks before the stop in\n{found}'


def test_no_node_logs_a_traceback_while_being_stopped(stress_run):
    stopped_at = stress_run['stopped_at']
    found = tracebacks(stress_run['logs'],
                       lambda path, text: text[stopped_at.get(path, len(text)):])
    assert not found, f'tracebacks while stopping in\n{found}'
