"""``experiment {1,2,3,netem,sweep}``: run one of the paper's experiments and analyse it.

* ``1``: one virtual testbed (UCLA: ten fleet_sim robots and the leader on a circle).
* ``2``: the paper's main experiment: UCLA and UC as separate ROS graphs (separate domains),
  ten virtual robots each, the leader on UCLA, the bridge (TLS on loopback) between them.
* ``3``: as 2, but UCLA runs the real micro-car driver against fake micro-cars on a pty
  (``--uc-testbed khepera3``: UC too runs a real driver, Khepera III against fake Player).
* ``--ucla-testbed tracked`` (1-3): UCLA's states come from the real tracker, which sees
  fleet_sim's true poses through its synthetic overhead camera.
* ``--sites ucla,uc,eth`` (2): two or more virtual sites (``--robots-per-site`` each), each
  on its own ROS domain, their bridges Zenoh clients of one router the runner starts (mutual
  TLS, access control): every site receives every other site's matrices.
* ``netem``: as 2, each site in its own network namespace, the link between them impaired
  (delay, jitter, loss) by swarm_testing's ``impair`` relay.
* ``sweep``: ``netem`` over a grid of delays and losses, and a figure of cohesion against them.

Each run leaves a folder: ``bags/<site>`` (rosbag2 MCAP), ``links/`` (delay CSVs),
``logs/``, ``certs/``, ``run.json``, ``figures/*.png`` and ``summary.json`` (``analyze``).
Every child process is stopped at the end and on Ctrl-C. A node that dies is named, with how it
ended and the last lines of its log.
"""

from __future__ import annotations

import argparse
from collections.abc import Callable
import dataclasses
import datetime
import json
import os
import pathlib
import shlex
import sys
import time
from typing import Any, TextIO

from swarm_experiments.analyze import analyze, format_summary
from swarm_experiments.bringup import (preflight, run_once_steps, signals_stop, start_nodes,
                                       start_router, StopSignal)
from swarm_experiments.errors import AnalysisError, ExperimentError, PlanError, SupervisorError
from swarm_experiments.plan import (router_step, SETTLE_AFTER_SOURCES_S, site_plan, SitePlan,
                                    Step)
from swarm_experiments.progress import Progress, received_counts
from swarm_experiments.report import build_report, FIGURE_CAPTIONS
from swarm_experiments.sites import (check_site, experiment_sites, EXPERIMENTS, free_tcp_port,
                                     router_sites, SiteConfig)
from swarm_experiments.supervisor import Supervisor
from swarm_experiments.sweep import DEFAULT_DELAYS_MS, DEFAULT_LOSSES_PERCENT

# Default run length, s: long enough for the swarm to gather round the leader and follow it
# most of a lap of its circle (1 m radius at 0.2 m/s: 31 s per lap).
DEFAULT_DURATION_S = 60.0
# Every site must publish its states, and the bridge connect, within this long of starting.
STARTUP_TIMEOUT_S = 30.0


def default_run_dir(experiment: str) -> pathlib.Path:
    """``runs/<UTC time>-exp<experiment>`` under the current directory."""
    stamp = datetime.datetime.now(datetime.timezone.utc).strftime('%Y%m%d-%H%M%S')
    return pathlib.Path('runs') / f'{stamp}-exp{experiment}'


def command_line(step: Step, netns: str | None) -> str:
    """Return the command the runner starts for ``step``, as a shell would run it.

    Nodes run inside the site's network namespace (``ip netns exec``); one-shot steps (the
    certificates) run on the host. Variables the step sets come first (``env K=V ...``).
    """
    argv = step.process(netns).argv if step.kind == 'node' else step.argv
    env = [f'{key}={value}' for key, value in step.env.items()]
    return shlex.join(['env', *env, *argv] if env else list(argv))


def run_sites(sites: list[SiteConfig], run_dir: pathlib.Path, duration_s: float, *,
              experiment: str, extra: dict[str, Any] | None = None,
              progress: bool = True, stream: TextIO = sys.stdout,
              progress_prefix: Callable[[], str] | None = None) -> dict[str, Any]:
    """Bring up ``sites``, run for ``duration_s``, stop everything, analyse the run folder.

    Args:
        sites: The sites (servers first).
        run_dir: The run folder to create (must not hold a run yet).
        duration_s: How long to run once the nodes are started, s.
        experiment: Its name, for run.json.
        extra: More run.json content (e.g. the impairment).
        progress: Show the progress line.
        stream: Where progress and the summary go.
        progress_prefix: Text in front of the progress line (a sweep's bar).

    Returns:
        The summary (also written to ``run_dir/summary.json``).

    Raises:
        ExperimentError: A node did not start or died (named, with how it ended and the last
            lines of its log), or the sites never came up.
        KeyboardInterrupt: Ctrl-C, SIGTERM or SIGHUP (after stopping every node and
            analysing what was recorded).

    """
    if (run_dir / 'bags').exists():
        raise ExperimentError(f'{run_dir} already holds a run (bags/); choose another --out')
    for site in sites:
        check_site(site)  # a bad option leaves no run folder behind
    run_dir.mkdir(parents=True, exist_ok=True)
    run_dir = run_dir.resolve()
    plans = [site_plan(site, run_dir, run_dir / 'certs') for site in sites]
    zenoh = [site for site in sites if site.transport == 'zenoh' and site.role != 'none']
    router = router_step(zenoh, run_dir) if zenoh else None
    for plan in plans:
        plan.prepare()
        for warning in preflight(plan.site):
            stream.write(f'experiment: site {plan.site.name}: warning: {warning}; starting '
                         'anyway (the node retries and says so)\n')
    info = {'experiment': experiment, 'duration_s': duration_s,
            'started_utc': datetime.datetime.now(datetime.timezone.utc).isoformat(),
            'sites': [dataclasses.asdict(s) for s in sites],
            'arenas': {s.name: {'arena_m': list(s.arena), 'frame_map': s.frame_map.as_list(),
                                'swarm_area': dataclasses.asdict(s.area)} for s in sites},
            'processes': {plan.site.name: [command_line(step, plan.site.netns)
                                           for step in plan.steps]
                          for plan in plans}}
    if router is not None:
        info['router'] = command_line(router, None)
    info.update(extra or {})
    (run_dir / 'run.json').write_text(json.dumps(info, indent=2) + '\n')

    interrupted = False
    try:
        with signals_stop(), Supervisor(run_dir / 'logs') as supervisor:
            monitor, started = _bring_up(supervisor, plans, run_dir / 'links', stream,
                                         progress_prefix, router)
            try:
                while (elapsed := time.monotonic() - started) < duration_s:
                    supervisor.check_alive()
                    if progress:
                        monitor.show(elapsed, duration_s, run_dir / 'links')
                    time.sleep(min(0.2, max(0.0, duration_s - elapsed)))
            except SupervisorError as error:
                raise ExperimentError(f'a node died during the run: {error}') from None
            finally:
                monitor.close()
            stream.write(f'experiment: stopping after {time.monotonic() - started:.1f} s\n')
            supervisor.stop(pause_after={0: SETTLE_AFTER_SOURCES_S})
    except (KeyboardInterrupt, StopSignal):
        interrupted = True
        stream.write('\nexperiment: interrupted; every node stopped\n')
    except ExperimentError as error:
        record_failure(run_dir, info, str(error))
        raise
    try:
        summary = analyze(run_dir)
    except AnalysisError as error:
        if interrupted:
            stream.write(f'experiment: nothing to analyse: {error}\n')
            raise KeyboardInterrupt from None
        raise ExperimentError(f'analysis of {run_dir}: {error}') from None
    stream.write(format_summary(summary) + '\n')
    stream.write(f'experiment: run folder {run_dir}\n')
    if interrupted:
        raise KeyboardInterrupt from None
    return summary


def record_failure(run_dir: pathlib.Path, info: dict[str, Any], error: str) -> None:
    """Leave a failed run's folder readable: the error in run.json, and its report page.

    The report holds what was recorded before the failure; when nothing can be analysed
    (no bag) it is a page of the error, the command lines and why there is nothing else.
    """
    info['error'] = error
    (run_dir / 'run.json').write_text(json.dumps(info, indent=2) + '\n')
    try:
        analyze(run_dir)
    except AnalysisError as why:
        summary = {'run': str(run_dir), 'experiment': info,
                   'figures_not_made': {name: str(why) for name in FIGURE_CAPTIONS}}
        (run_dir / 'report.html').write_text(build_report(summary, {}, None),
                                             encoding='utf-8')


def _bring_up(supervisor: Supervisor, plans: list[SitePlan], links_dir: pathlib.Path,
              stream: TextIO, prefix: Callable[[], str] | None = None,
              router: Step | None = None) -> tuple[Progress, float]:
    """Start every site and wait until all are up; return the watcher and the start time.

    ``router``: the Zenoh router of the sites, started (and listening) before them.

    Raises:
        ExperimentError: A node died or never got ready (named, with its last log lines), or
            a site is not up within STARTUP_TIMEOUT_S.

    """
    sites = [plan.site for plan in plans]
    try:
        run_once_steps(plans)
        if router is not None:
            start_router(supervisor, router)
        start_nodes(supervisor, plans)
    except SupervisorError as error:
        raise ExperimentError(f'not every site came up: {error}') from None
    started = time.monotonic()
    # Namespaced sites are out of the runner's DDS reach: progress from the CSVs.
    monitor = Progress(sites, stream, use_ros=all(s.netns is None for s in sites),
                       prefix=prefix)
    try:
        _wait_up(supervisor, monitor, started, sites, links_dir)
    except BaseException:
        monitor.close()
        raise
    return monitor, started


def _wait_up(supervisor: Supervisor, monitor: Progress, started: float,
             sites: list[SiteConfig], links_dir: pathlib.Path) -> None:
    """Wait until every site publishes (and its bridge delivers); raise if it never does."""
    while True:
        try:
            supervisor.check_alive()
        except SupervisorError as error:
            raise ExperimentError(f'not every site came up: {error}') from None
        up = monitor.site_up() if monitor.watching else _links_up(sites, links_dir)
        if all(up.values()):
            return
        if time.monotonic() - started > STARTUP_TIMEOUT_S:
            down = [site for site, ok in up.items() if not ok]
            raise ExperimentError(
                f'sites {down} not up after {STARTUP_TIMEOUT_S:.0f} s (no states, or no '
                f'remote states through the bridge); see the logs in {supervisor.log_dir}')
        time.sleep(0.1)


def _links_up(sites: list[SiteConfig], links_dir: pathlib.Path) -> dict[str, bool]:
    """Per bridged site: its delay logs have a matrix of every peer (no DDS reach here)."""
    counts = received_counts(links_dir)
    return {site.name: all(counts.get((site.name, peer), 0) > 0 for peer in site.peer_names)
            for site in sites if site.role != 'none'}


def with_gains(sites: list[SiteConfig], entries: list[str]) -> list[SiteConfig]:
    """Return ``sites`` with ``SITE:NAME=VALUE`` gains added; raise PlanError naming a bad one."""
    gains: dict[str, list[str]] = {}
    names = {site.name for site in sites}
    for entry in entries:
        site, sep, gain = entry.partition(':')
        if not sep or site not in names:
            raise PlanError(f'--gains {entry!r}: must be SITE:NAME=VALUE, SITE one of '
                            f'{", ".join(sorted(names))}')
        gains.setdefault(site, []).append(gain)
    return [dataclasses.replace(site, gains=(*site.gains, *gains.get(site.name, ())))
            for site in sites]


def _numbers(text: str) -> list[float]:
    """Parse ``0,100,250`` (argparse type: a bad list is a usage error)."""
    try:
        return [float(part) for part in text.split(',')]
    except ValueError:
        raise argparse.ArgumentTypeError(f'{text!r} is not a comma-separated list of numbers') \
            from None


def _names(text: str) -> list[str]:
    """Parse ``ucla,uc,eth`` (argparse type)."""
    return [name for name in text.split(',') if name]


def hardware_sources(args: argparse.Namespace) -> dict[str, dict[str, Any]]:
    """Return each site's real sources from the ``--<site>-...`` options (SiteConfig fields)."""
    sources: dict[str, dict[str, Any]] = {}
    for site in ('ucla', 'uc'):
        fields: dict[str, Any] = {}
        if getattr(args, f'{site}_camera'):
            fields['cameras'] = tuple(getattr(args, f'{site}_camera'))
        for name in ('tracker_arena', 'calibration'):
            if getattr(args, f'{site}_{name}') is not None:
                fields[name] = getattr(args, f'{site}_{name}')
        if fields:
            sources[site] = fields
    if args.ucla_radio is not None:
        sources.setdefault('ucla', {})['radio'] = args.ucla_radio
    if args.uc_player_hosts is not None:
        sources.setdefault('uc', {})['player_hosts'] = tuple(
            h for h in args.uc_player_hosts.split(',') if h)
    return sources


def build_parser() -> argparse.ArgumentParser:
    """Return the command line of ``experiment`` (``scripts/experiment.sh``)."""
    parser = argparse.ArgumentParser(
        prog='experiment', formatter_class=argparse.RawDescriptionHelpFormatter,
        description="Run one of the paper's experiments on this machine and analyse it.",
        epilog=__doc__.split('\n', 2)[2].replace('``', ''))
    parser.add_argument('experiment', nargs='?', default='2',
                        choices=EXPERIMENTS,
                        help="which experiment (default: 2, the paper's main one)")
    parser.add_argument('--duration', type=float, default=None,
                        help=f'seconds to run (default {DEFAULT_DURATION_S:.0f}; '
                             'sweep: per point, default 30)')
    parser.add_argument('--out', type=pathlib.Path, default=None,
                        help='run folder (default runs/<UTC time>-exp<N>)')
    parser.add_argument('--domain-base', type=int,
                        default=int(os.environ.get('ROS_DOMAIN_ID', '50')),
                        help='sites use ROS domains base+1 (UCLA) and base+2 (UC); '
                             'default $ROS_DOMAIN_ID or 50')
    parser.add_argument('--delay-ms', type=float, default=60.0, help='netem: one-way delay')
    parser.add_argument('--jitter-ms', type=float, default=10.0, help='netem: delay jitter')
    parser.add_argument('--loss-percent', type=float, default=1.0, help='netem: packet loss')
    parser.add_argument('--delays-ms', type=_numbers,
                        default=','.join(f'{d:g}' for d in DEFAULT_DELAYS_MS),
                        help='sweep: one-way delays, comma-separated (default: %(default)s)')
    parser.add_argument('--losses-percent', type=_numbers,
                        default=','.join(f'{p:g}' for p in DEFAULT_LOSSES_PERCENT),
                        help='sweep: losses, comma-separated (default: %(default)s)')
    parser.add_argument('--ucla-testbed', choices=('virtual', 'tracked', 'microcar'),
                        default=None,
                        help='experiments 1-3: UCLA as fleet_sim, as fleet_sim seen by the real '
                             'tracker (synthetic camera), or the micro-car driver against '
                             'fake cars (default: microcar for 3, else virtual)')
    parser.add_argument('--uc-testbed', choices=('virtual', 'khepera3'), default='virtual',
                        help='experiments 2 and 3: UC as fleet_sim (default) or the real '
                             'Khepera III driver against fake Player servers')
    parser.add_argument('--gains', action='append', default=[], metavar='SITE:NAME=VALUE',
                        help="experiments 1-3: a model gain of one site's controller (per-site "
                             'gains), e.g. ucla:Cl=0.01; repeat for more')
    parser.add_argument('--sites', type=_names, default=None, metavar='SITE,SITE,...',
                        help='experiment 2: these virtual sites (two or more, e.g. '
                             'ucla,uc,eth), each on its own ROS domain (base+1, base+2, ...), '
                             'joined through one Zenoh router the runner starts')
    parser.add_argument('--robots-per-site', type=int, default=10,
                        help='with --sites: followers per site (default %(default)s)')
    parser.add_argument('--no-progress', action='store_true', help='no progress line')
    real = parser.add_argument_group(
        'real hardware, experiments 1-3 (default: the fakes and the synthetic camera; '
        'docs/bringup.md; the same as site.sh --radio, --player-hosts, --camera, '
        '--tracker-arena, --calibration)')
    real.add_argument('--ucla-radio', metavar='URL',
                      help="UCLA (microcar): the radio's pyserial URL (/dev/ttyUSB0, "
                           'socket://HOST:PORT, rfc2217://HOST:PORT)')
    real.add_argument('--uc-player-hosts', metavar='HOST[:PORT],...',
                      help="UC (khepera3): each robot's Player server, robot_ids order")
    for site in ('ucla', 'uc'):
        real.add_argument(f'--{site}-camera', metavar='[NAME=]SOURCE', action='append',
                          help=f'{site.upper()}: a tracker camera (repeat for more), or none')
        real.add_argument(f'--{site}-tracker-arena', metavar='FILE',
                          help=f"{site.upper()}: the arena YAML of the floor's tags")
        real.add_argument(f'--{site}-calibration', metavar='FILE',
                          help=f"{site.upper()}: the tracker's calibration file")
    return parser


def main(argv: list[str] | None = None) -> int:
    """Command-line entry point."""
    args = build_parser().parse_args(argv)
    out = args.out or default_run_dir(args.experiment)
    try:
        if args.sites is not None:
            if args.experiment != '2' or hardware_sources(args) or args.ucla_testbed \
                    or args.uc_testbed != 'virtual':
                raise ExperimentError('--sites runs experiment 2 with virtual sites only')
            duration = DEFAULT_DURATION_S if args.duration is None else args.duration
            router = f'tls/127.0.0.1:{free_tcp_port()}'
            sites = with_gains(router_sites(args.sites, args.domain_base, router,
                                            args.robots_per_site), args.gains)
            run_sites(sites, out, duration, experiment='2',
                      progress=not args.no_progress)
        elif args.experiment in ('1', '2', '3'):
            duration = DEFAULT_DURATION_S if args.duration is None else args.duration
            sites = experiment_sites(args.experiment, args.domain_base, free_tcp_port(),
                                     uc_testbed=args.uc_testbed,
                                     ucla_testbed=args.ucla_testbed,
                                     hardware_sources=hardware_sources(args))
            sites = with_gains(sites, args.gains)
            run_sites(sites, out, duration, experiment=args.experiment,
                      progress=not args.no_progress)
        else:
            if hardware_sources(args):
                raise ExperimentError(f'real hardware options are for experiments 1-3, not '
                                      f'{args.experiment}')
            from swarm_experiments import netem
            if args.experiment == 'netem':
                duration = DEFAULT_DURATION_S if args.duration is None else args.duration
                netem.run_netem(out, duration, args.domain_base, args.delay_ms,
                                args.jitter_ms, args.loss_percent,
                                progress=not args.no_progress)
            else:
                duration = 30.0 if args.duration is None else args.duration
                netem.run_sweep(out, duration, args.domain_base, args.delays_ms,
                                args.losses_percent, progress=not args.no_progress)
                print(f'experiment: sweep {out / "sweep.json"}, figure {out / "sweep.png"}')
    except ExperimentError as error:
        print(f'experiment: {error}', file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        return 130
    return 0


if __name__ == '__main__':
    sys.exit(main())
