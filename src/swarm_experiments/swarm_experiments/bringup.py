"""Bringing sites up from their plans, and ``site``: one site by hand (``scripts/site.sh``).

Pure module (no rclpy). The experiment runner and ``site`` start a plan the same way: each
one-shot step to completion (once, however many sites share it), then every node in its own
process group, the recorders first and the others once each recorder's bag is open (so the
bags hold the others' first messages). ``site`` then serves until Ctrl-C (or SIGTERM/SIGHUP),
reporting each node that exits, and stops every node in order: SIGINT, SIGTERM, SIGKILL.
"""

from __future__ import annotations

import argparse
from collections.abc import Callable, Iterator, Sequence
import contextlib
import dataclasses
import os
import pathlib
import signal
import subprocess
import sys
import time
from types import FrameType
from typing import Any

from swarm_experiments import hardware
from swarm_experiments.errors import ExperimentError, PlanError, SupervisorError
from swarm_experiments.plan import (RECORDER_READY, ROUTER_READY, router_step,
                                    SETTLE_AFTER_SOURCES_S, site_plan, SitePlan, Step)
from swarm_experiments.sites import DEFAULT_LISTEN, ROLES, SITE_PRESETS, SiteConfig, TRANSPORTS
from swarm_experiments.supervisor import Child, describe_exit, Supervisor
from swarm_experiments.testbeds import TESTBEDS

# A one-shot step (make_certs) gets this long to finish.
ONCE_TIMEOUT_S = 60.0
# Every recorder must have its bag open this long after it started.
RECORDER_TIMEOUT_S = 20.0
# The Zenoh router must listen this long after it started.
ROUTER_TIMEOUT_S = 20.0


class StopSignal(BaseException):  # noqa: N818 (a signal, like KeyboardInterrupt, not an error)
    """SIGTERM or SIGHUP arrived: stop everything as for Ctrl-C."""


def _raise_stop(signum: int, frame: FrameType | None) -> None:
    raise StopSignal(signal.Signals(signum).name)


@contextlib.contextmanager
def signals_stop() -> Iterator[None]:
    """Inside, SIGTERM and SIGHUP raise ``StopSignal`` in the main thread, as Ctrl-C raises."""
    old = {sig: signal.signal(sig, _raise_stop) for sig in (signal.SIGTERM, signal.SIGHUP)}
    try:
        yield
    finally:
        for sig, handler in old.items():
            signal.signal(sig, handler)


def run_once(step: Step, log_dir: pathlib.Path) -> None:
    """Run a one-shot step to completion, bounded; raise SupervisorError if it fails."""
    log_path = log_dir / (step.name.replace('/', '_') + '.log')
    log_dir.mkdir(parents=True, exist_ok=True)
    with open(log_path, 'wb') as log:
        try:
            result = subprocess.run(list(step.argv), stdout=log, stderr=subprocess.STDOUT,
                                    env=dict(os.environ, **step.env), timeout=ONCE_TIMEOUT_S)
        except (OSError, subprocess.TimeoutExpired) as error:
            raise SupervisorError(f'{step.name} failed: {error} (log {log_path})') from None
    if result.returncode != 0:
        raise SupervisorError(f'{step.name} {describe_exit(result.returncode)} '
                              f'(log {log_path})')


def run_once_steps(plans: Sequence[SitePlan]) -> None:
    """Run every one-shot step of ``plans``, each distinct command once (shared certificates)."""
    done: set[tuple[str, ...]] = set()
    for plan in plans:
        for step in plan.steps:
            if step.kind == 'once' and step.argv not in done:
                run_once(step, plan.log_dir)
                done.add(step.argv)


def start_nodes(supervisor: Supervisor, plans: Sequence[SitePlan],
                started: Callable[[Child], None] | None = None,
                recorder_timeout_s: float = RECORDER_TIMEOUT_S) -> list[Child]:
    """Start every node of ``plans``: the recorders, and once their bags are open, the rest.

    Args:
        supervisor: Starts the children (logs in its folder) and stops them on exit.
        plans: The sites' plans, in start order (servers first).
        started: Called with each child as it starts (e.g. to say so).
        recorder_timeout_s: How long each recorder may take to open its bag.

    Returns:
        The children, in start order.

    Raises:
        SupervisorError: A node could not start, died, or a recorder never opened its bag.

    """
    nodes = [(plan.site.netns, step) for plan in plans for step in plan.steps
             if step.kind == 'node']
    children = []
    for want_recorders in (True, False):
        batch = []
        for netns, step in nodes:
            if step.name.endswith('/recorder') == want_recorders:
                batch.append(supervisor.start(step.process(netns)))
                if started is not None:
                    started(batch[-1])
        if want_recorders:
            _wait_recorders(supervisor, batch, recorder_timeout_s)
        children += batch
    return children


def start_router(supervisor: Supervisor, router: Step,
                 timeout_s: float = ROUTER_TIMEOUT_S) -> Child:
    """Start the Zenoh router and wait until it listens; raise SupervisorError if it never does.

    The sites' bridges are its clients: a client finding no router at start gives up.
    """
    child = supervisor.start(router.process())
    deadline = time.monotonic() + timeout_s
    while ROUTER_READY not in child.log_path.read_text():
        supervisor.check_alive()
        if time.monotonic() > deadline:
            raise SupervisorError(f'the router does not listen after {timeout_s:.0f} s '
                                  f'(log {child.log_path})')
        time.sleep(0.05)
    return child


def _wait_recorders(supervisor: Supervisor, recorders: list[Child], timeout_s: float) -> None:
    """Wait until each recorder has its bag open (its log says so); raise if one never does."""
    deadline = time.monotonic() + timeout_s
    waiting = list(recorders)
    while waiting:
        supervisor.check_alive()
        waiting = [c for c in waiting if RECORDER_READY not in c.log_path.read_text()]
        if waiting and time.monotonic() > deadline:
            raise SupervisorError(
                f'{waiting[0].spec.name} did not open its bag within {timeout_s:.0f} s '
                f'(log {waiting[0].log_path})')
        time.sleep(0.05)


def serve(plan: SitePlan, say: Callable[[str], None], router: Step | None = None) -> int:
    """Bring ``plan``'s site up and keep it up until Ctrl-C; return the exit status.

    ``router``: a Zenoh router to run too, started (and listening) before the site's nodes.

    130 after Ctrl-C (or SIGTERM/SIGHUP); else, once every node has exited by itself, 0 if
    all exited with status 0, 1 otherwise.
    """
    site = plan.site
    with signals_stop(), Supervisor(plan.log_dir) as supervisor:
        try:
            run_once_steps([plan])
            if router is not None:
                child = start_router(supervisor, router)
                say(f'started router (pid {child.process.pid}, log {child.log_path})')
            start_nodes(supervisor, [plan], lambda child: say(
                f'started {child.spec.name} (pid {child.process.pid}, log {child.log_path})'))
            say(f'site {site.name} up on ROS_DOMAIN_ID={site.domain}; Ctrl-C stops it')
            reported: set[str] = set()
            while len(reported) < len(supervisor.children):
                for child in supervisor.dead():
                    if child.spec.name not in reported:
                        reported.add(child.spec.name)
                        say(child.death_report(lines=3))
                time.sleep(0.2)
            return 0 if all(c.process.returncode == 0 for c in supervisor.children) else 1
        except (KeyboardInterrupt, StopSignal):
            say(f'stopping {site.name}')
            supervisor.stop(pause_after={0: SETTLE_AFTER_SOURCES_S})
            return 130


def preflight(site: SiteConfig) -> list[str]:
    """Probe ``site``'s real hardware sources; return one warning per source that is down."""
    return hardware.preflight(site.radio, site.player_hosts, site.camera_sources)


def _site_from_args(args: argparse.Namespace) -> SiteConfig:
    """Return the site the command line asks for: a preset (ucla, uc) with its options."""
    preset = SITE_PRESETS.get(args.site)
    if preset is None and (args.domain is None or args.robots is None):
        raise PlanError(f'site {args.site!r} is not a preset ({", ".join(SITE_PRESETS)}): '
                        'give --domain and --robots')
    site = preset or SiteConfig(args.site, args.domain)
    changes: dict[str, Any] = {}
    for name in ('domain', 'role', 'robots', 'testbed', 'seed', 'listen', 'transport',
                 'router'):
        if getattr(args, name) is not None:
            changes[name] = getattr(args, name)
    if args.transport == 'zenoh' and args.role is None:
        changes['role'] = 'client'  # of the router
    if args.peers is not None:
        changes['peers'] = tuple(p for p in args.peers.split(',') if p)
    if args.peer_testbeds is not None:
        changes['peer_testbeds'] = tuple(p for p in args.peer_testbeds.split(',') if p)
    for name in ('radio', 'tracker_arena', 'calibration'):
        if getattr(args, name) is not None:
            changes[name] = getattr(args, name)
    if args.player_hosts is not None:
        changes['player_hosts'] = tuple(h for h in args.player_hosts.split(',') if h)
    if args.camera:
        changes['cameras'] = tuple(args.camera)
    if args.leader is not None:
        if args.leader != 'none' and not args.leader.isdigit():
            raise PlanError(f'--leader must be an id or none (got {args.leader!r})')
        changes['leader'] = None if args.leader == 'none' else int(args.leader)
    return dataclasses.replace(site, record=not args.no_record, **changes)


def build_parser() -> argparse.ArgumentParser:
    """Return the command line of ``site`` (``scripts/site.sh``)."""
    parser = argparse.ArgumentParser(
        prog='site', description='Bring up one swarmnet site: one process per node, in the '
        'namespace /SITE, until Ctrl-C.', epilog='Presets: ucla (client, followers 1-10, '
        'leader 0, domain 51, seed 1) and uc (server, followers 101-110, no leader, domain 52, '
        'seed 2); any other site needs --domain and --robots.')
    parser.add_argument('site', help='site name (namespace /SITE)')
    parser.add_argument('--domain', type=int, help='ROS_DOMAIN_ID of this site')
    parser.add_argument('--role', choices=ROLES, help='bridge role (none: no bridge)')
    parser.add_argument('--listen', help=f'where a server listens (default {DEFAULT_LISTEN})')
    parser.add_argument('--peers', help='bridge peers, comma-separated: NAME@HOST:PORT to dial '
                        '(client), NAME to accept (server)')
    parser.add_argument('--transport', choices=TRANSPORTS,
                        help='bridge transport: tls (links, default) or zenoh (a client of '
                        'the Zenoh router at --router; --peers then names every other site)')
    parser.add_argument('--router', metavar='ENDPOINT',
                        help="zenoh: the router's endpoint, e.g. tls/192.0.2.1:7447")
    parser.add_argument('--start-router', action='store_true',
                        help='zenoh: also run the router here, listening on --router, for this '
                        'site and its peers (their certificates from the same CA: --certs)')
    parser.add_argument('--robots', help='follower ids: 1-10 or 1,2,3')
    parser.add_argument('--leader', help="this site's leader robot id, or none")
    parser.add_argument('--testbed', choices=TESTBEDS,
                        help='virtual (fleet_sim, default), tracked (fleet_sim seen by the '
                        'tracker), microcar or khepera3 (real drivers against fake robots)')
    parser.add_argument('--seed', type=int, help='fleet simulator seed (start poses)')
    parser.add_argument('--peer-testbeds',
                        help="peers' testbeds, comma-separated SITE=TESTBED, when their robots "
                        "track another control point than this site's (e.g. ucla=microcar "
                        'at a khepera3 site); the controller models them there')
    parser.add_argument('--run-dir', type=pathlib.Path,
                        help='logs/, bags/SITE, links/ and certs/ go here '
                        '(default $SWARMNET_ROOT/runs/site-SITE)')
    parser.add_argument('--certs', type=pathlib.Path,
                        help='TLS certificates (default RUN_DIR/certs, made if absent)')
    parser.add_argument('--no-record', action='store_true', help='no rosbag2 recorder')
    hardware_options = parser.add_argument_group(
        'real hardware (default: the fakes and the synthetic camera; see docs/bringup.md)')
    hardware_options.add_argument(
        '--radio', metavar='URL',
        help='microcar: the radio, a pyserial URL (/dev/ttyUSB0, socket://HOST:PORT, '
        'rfc2217://HOST:PORT); no fake micro-cars are started')
    hardware_options.add_argument(
        '--player-hosts', metavar='HOST[:PORT],...',
        help="khepera3: each robot's Player server (port 6665 if not given), in robot_ids "
        'order (the leader first); no fake Player servers are started')
    hardware_options.add_argument(
        '--camera', metavar='[NAME=]SOURCE', action='append',
        help='a tracker camera (repeat for more; unnamed: top, top2, ...): a device index, '
        '/dev/videoN, a stream URL (rtsp://...), a video file, an image folder, synthetic, or '
        'none (no tracker). Default: synthetic for tracked, none for microcar and khepera3 '
        "(states from the robots' own reports); with a camera the drivers relay the "
        "tracker's poses to the robots (GPS relay)")
    hardware_options.add_argument(
        '--tracker-arena', metavar='FILE',
        help="the arena YAML of the floor's reference tags and the robots' tags (required "
        'with a real camera)')
    hardware_options.add_argument(
        '--calibration', metavar='FILE',
        help="the tracker's calibration file (from calibrate); default: calibrate from the "
        'reference tags at start')
    hardware_options.add_argument(
        '--check', action='store_true',
        help='probe the real hardware sources (radio, Player hosts, cameras) and exit: 0 if '
        'every one answers, 1 otherwise')
    parser.add_argument('--print', action='store_true',
                        help='print the plan instead of running it: one '
                        '"once|node<TAB>name<TAB>command" line per step')
    return parser


def main(argv: list[str] | None = None) -> int:
    """Command-line entry point of ``site``."""
    args = build_parser().parse_args(argv)

    def say(text: str) -> None:
        print(f'site: {text}', file=sys.stderr, flush=True)

    try:
        site = _site_from_args(args)
        root = pathlib.Path(os.environ.get('SWARMNET_ROOT', '.'))
        run_dir = (args.run_dir or root / 'runs' / f'site-{site.name}').absolute()
        certs = args.certs.absolute() if args.certs else None
        plan = site_plan(site, run_dir, certs)
        router = router_step([site], run_dir, certs) if args.start_router else None
        if args.check:
            warnings = preflight(site)
            for warning in warnings:
                say(f'warning: {warning}')
            say('some hardware sources do not answer' if warnings else
                'every real hardware source answers (fakes, where no source is given, start '
                'with the site)')
            return 1 if warnings else 0
        plan.prepare()
        if args.print:
            print('\n'.join(step.line() for step in (
                plan.steps if router is None else (*plan.steps, router))))
            return 0
        for warning in preflight(site):
            say(f'warning: {warning}; starting anyway (the node retries and says so)')
        return serve(plan, say, router)
    except ExperimentError as error:
        print(f'site: {error}', file=sys.stderr)
        return 1


if __name__ == '__main__':
    sys.exit(main())
