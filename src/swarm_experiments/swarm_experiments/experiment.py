"""``experiment {1,2,3,netem,sweep}``: run one of the paper's experiments and analyse it.

* ``1``: one virtual testbed (UCLA: ten fleet_sim robots and the leader on a circle).
* ``2``: the paper's main experiment: UCLA and UC as separate ROS graphs (separate domains),
  ten virtual robots each, the leader on UCLA, the bridge (TLS on loopback) between them.
* ``3``: as 2, but UCLA runs the real micro-car driver against fake micro-cars on a pty
  (``--uc-testbed khepera3``: UC too runs a real driver, Khepera III against fake Player).
* ``--ucla-testbed tracked`` (1-3): UCLA's states come from the real tracker, which sees
  fleet_sim's true poses through its synthetic overhead camera.
* ``netem``: as 2, each site in its own network namespace, the link between them impaired
  (delay, jitter, loss) by swarm_bridge's ``impair``.
* ``sweep``: ``netem`` over a grid of delays and losses, and a figure of cohesion against them.

Each run leaves a folder: ``bags/<site>`` (rosbag2 MCAP), ``links/`` (delay CSVs),
``logs/``, ``certs/``, ``run.json``, ``figures/*.png`` and ``summary.json`` (``analyze``).
Every child process is stopped at the end and on Ctrl-C.
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import pathlib
import shutil
import signal
import subprocess
import sys
import time
from types import FrameType
from typing import Any, TextIO

from swarm_experiments.analysis import AnalysisError, merge_frame, swarm_metrics
from swarm_experiments.analyze import analyze, format_summary
from swarm_experiments.figures import plot_sweep
from swarm_experiments.plan import (experiment_sites, find_site_script, free_tcp_port,
                                    PlanError, RECORDER_READY, SETTLE_AFTER_SOURCES_S,
                                    site_plan, SiteConfig)
from swarm_experiments.supervisor import Child, ProcessSpec, Supervisor, SupervisorError
from swarm_msgs_py.state_matrix import SiteStates

# Default run length, s: long enough for the swarm to gather round the leader and follow it
# most of a lap of its circle (1 m radius at 0.2 m/s: 31 s per lap).
DEFAULT_DURATION_S = 60.0
# Every site must publish its states, and the bridge connect, within this long of starting.
STARTUP_TIMEOUT_S = 30.0


class ExperimentError(Exception):
    """An experiment that could not run; the message names the step and the log to read."""


class Stop(Exception):
    """SIGTERM or SIGHUP to the runner: stop everything as for Ctrl-C."""


def _raise_stop(signum: int, frame: FrameType | None) -> None:
    raise Stop(signal.Signals(signum).name)


def default_run_dir(experiment: str) -> pathlib.Path:
    """``runs/<UTC time>-exp<experiment>`` under the current directory."""
    stamp = datetime.datetime.now(datetime.timezone.utc).strftime('%Y%m%d-%H%M%S')
    return pathlib.Path('runs') / f'{stamp}-exp{experiment}'


class Progress:
    """The one updating progress line: elapsed, matrices each way, delay, swarm metrics."""

    def __init__(self, sites: list[SiteConfig], stream: TextIO, use_ros: bool) -> None:
        """Watch ``sites`` (over ROS when ``use_ros``, else from the link CSVs)."""
        self.stream = stream
        self.tty = stream.isatty()
        self._last_print = 0.0
        self._monitors: list[Any] = []
        self._sites = sites
        if use_ros:
            self._start_monitors()

    def _start_monitors(self) -> None:
        import rclpy
        from rclpy.context import Context
        from rclpy.signals import SignalHandlerOptions

        from swarm_experiments.monitor import MonitorThread, SiteMonitor
        for site in self._sites:
            context = Context()
            rclpy.init(context=context, domain_id=site.domain,
                       signal_handler_options=SignalHandlerOptions.NO)
            self._monitors.append(MonitorThread(SiteMonitor(site.name, context), context))

    @property
    def watching(self) -> bool:
        """Whether the sites are watched over ROS (not from inside network namespaces)."""
        return bool(self._monitors)

    def site_up(self) -> dict[str, bool]:
        """Per site: its own states seen, and (with a bridge) remote states received."""
        up = {}
        for thread in self._monitors:
            own, remote, _ = thread.monitor.snapshot()
            site = next(s for s in self._sites if s.name == thread.monitor.site)
            up[site.name] = own is not None and (site.role == 'none' or bool(remote))
        return up

    def line(self, elapsed_s: float, duration_s: float, links_dir: pathlib.Path) -> str:
        """Return the progress text now."""
        parts = [f'[{elapsed_s:5.1f}/{duration_s:.0f} s]']
        if self._monitors:
            states: list[SiteStates] = []
            for thread in self._monitors:
                own, remote, links = thread.monitor.snapshot()
                for peer, stats in sorted(links.items()):
                    parts.append(f'{peer}->{thread.monitor.site} {stats.received} rx '
                                 f'{stats.lost} lost {stats.delay_mean * 1e3:.2f} ms')
                if thread.monitor.site == 'ucla' or not states:
                    states = ([own] if own is not None else []) + list(remote.values())
            if states:
                metrics = swarm_metrics(merge_frame(elapsed_s, states))
                parts.append(f'{int(metrics["robots"] or 0)} robots')
                for key, label, unit in (('speed_std', 'speed std', 'm/s'),
                                         ('leader_distance_mean', 'to leader', 'm'),
                                         ('closest_pair', 'closest', 'm')):
                    if metrics.get(key) is not None:
                        parts.append(f'{label} {metrics[key]:.3f} {unit}')
        else:
            for csv_path in sorted(links_dir.glob('link_*_from_*.csv')):
                rows = max(0, sum(1 for _ in open(csv_path)) - 1)
                site, peer = csv_path.stem[len('link_'):].split('_from_', 1)
                parts.append(f'{peer}->{site} {rows} rx')
        return ' | '.join(parts)

    def show(self, elapsed_s: float, duration_s: float, links_dir: pathlib.Path) -> None:
        """Refresh the line (every 0.5 s on a terminal, every 10 s in a log)."""
        now = time.monotonic()
        if now - self._last_print < (0.5 if self.tty else 10.0):
            return
        self._last_print = now
        text = self.line(elapsed_s, duration_s, links_dir)
        if self.tty:
            # One terminal line, or the carriage return no longer rewrites it.
            width = shutil.get_terminal_size().columns
            self.stream.write('\r\x1b[K' + text[:max(20, width - 1)])
        else:
            self.stream.write(text + '\n')
        self.stream.flush()

    def close(self) -> None:
        """End the line and stop the ROS monitors."""
        if self.tty:
            self.stream.write('\n')
        for thread in self._monitors:
            thread.stop()


def run_sites(sites: list[SiteConfig], run_dir: pathlib.Path, duration_s: float, *,
              experiment: str, extra: dict[str, Any] | None = None,
              progress: bool = True, stream: TextIO = sys.stdout) -> dict[str, Any]:
    """Bring up ``sites``, run for ``duration_s``, stop everything, analyse the run folder.

    Args:
        sites: The sites (servers first).
        run_dir: The run folder to create (must not hold a run yet).
        duration_s: How long to run once the nodes are started, s.
        experiment: Its name, for run.json.
        extra: More run.json content (e.g. the impairment).
        progress: Show the progress line.
        stream: Where progress and the summary go.

    Returns:
        The summary (also written to ``run_dir/summary.json``).

    Raises:
        ExperimentError: A node did not start or died, or the sites never came up.

    """
    if (run_dir / 'bags').exists():
        raise ExperimentError(f'{run_dir} already holds a run (bags/); choose another --out')
    run_dir.mkdir(parents=True, exist_ok=True)
    run_dir = run_dir.resolve()
    certs = run_dir / 'certs'
    site_script = find_site_script()
    try:
        plans = {site.name: site_plan(site_script, site, run_dir, certs) for site in sites}
    except PlanError as error:
        raise ExperimentError(str(error)) from None
    info = {'experiment': experiment, 'duration_s': duration_s,
            'started_utc': datetime.datetime.now(datetime.timezone.utc).isoformat(),
            'sites': [{'name': s.name, 'domain': s.domain, 'role': s.role,
                       'testbed': s.testbed, 'robots': s.robots, 'leader': s.leader,
                       'netns': s.netns, 'options': list(s.options)} for s in sites],
            'processes': {name: [' '.join(step.argv) for step in steps]
                          for name, steps in plans.items()}}
    info.update(extra or {})
    (run_dir / 'run.json').write_text(json.dumps(info, indent=2) + '\n')

    old_handlers = {sig: signal.signal(sig, _raise_stop)
                    for sig in (signal.SIGTERM, signal.SIGHUP)}
    interrupted = None
    try:
        with Supervisor(run_dir / 'logs') as supervisor:
            once_done = set()
            for site in sites:
                for step in plans[site.name]:
                    if step.kind == 'once' and step.name.split('/')[-1] not in once_done:
                        _run_once(step.process(None), run_dir / 'logs')
                        once_done.add(step.name.split('/')[-1])
            # Recorders first, and ready, so the bags start with the other nodes' first
            # messages (less the DDS discovery time of each new publisher).
            nodes = [(site, step) for site in sites for step in plans[site.name]
                     if step.kind == 'node']
            recorders = [supervisor.start(step.process(site.netns)) for site, step in nodes
                         if step.name.endswith('/recorder')]
            try:
                _wait_recorders(supervisor, recorders)
            except SupervisorError as error:
                raise ExperimentError(str(error)) from None
            for site, step in nodes:
                if not step.name.endswith('/recorder'):
                    supervisor.start(step.process(site.netns))
            started = time.monotonic()
            # Namespaced sites are out of the runner's DDS reach: progress from the CSVs.
            monitor = Progress(sites, stream, use_ros=all(s.netns is None for s in sites))
            try:
                _wait_up(supervisor, monitor, started, sites, run_dir / 'links')
                while (elapsed := time.monotonic() - started) < duration_s:
                    supervisor.check_alive()
                    if progress:
                        monitor.show(elapsed, duration_s, run_dir / 'links')
                    time.sleep(min(0.2, max(0.0, duration_s - elapsed)))
            except SupervisorError as error:
                raise ExperimentError(str(error)) from None
            finally:
                monitor.close()
            stream.write(f'experiment: stopping after {time.monotonic() - started:.1f} s\n')
            supervisor.stop(pause_after={0: SETTLE_AFTER_SOURCES_S})
    except (KeyboardInterrupt, Stop) as stop:
        interrupted = stop
        stream.write('\nexperiment: interrupted; every node stopped\n')
    finally:
        for sig, handler in old_handlers.items():
            signal.signal(sig, handler)
    try:
        summary = analyze(run_dir)
    except AnalysisError as error:
        if interrupted is not None:
            stream.write(f'experiment: nothing to analyse: {error}\n')
            raise KeyboardInterrupt from None
        raise ExperimentError(f'analysis of {run_dir}: {error}') from None
    stream.write(format_summary(summary) + '\n')
    stream.write(f'experiment: run folder {run_dir}\n')
    if interrupted is not None:
        raise KeyboardInterrupt from None
    return summary


def _run_once(spec: ProcessSpec, log_dir: pathlib.Path) -> None:
    """Run a one-shot step (e.g. make_certs) to completion, bounded."""
    log_path = log_dir / (spec.name.replace('/', '_') + '.log')
    log_dir.mkdir(parents=True, exist_ok=True)
    with open(log_path, 'wb') as log:
        try:
            result = subprocess.run(list(spec.argv), stdout=log, stderr=subprocess.STDOUT,
                                    env=dict(os.environ, **spec.env), timeout=60)
        except (OSError, subprocess.TimeoutExpired) as error:
            raise ExperimentError(f'{spec.name} failed: {error} (log {log_path})') from None
    if result.returncode != 0:
        raise ExperimentError(f'{spec.name} exited with {result.returncode} (log {log_path})')


def _wait_recorders(supervisor: Supervisor, recorders: list[Child],
                    timeout_s: float = 20.0) -> None:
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


def _links_up(sites: list[SiteConfig], links_dir: pathlib.Path) -> dict[str, bool]:
    """Per bridged site: its delay log has a received matrix (the runner cannot see DDS)."""
    up = {}
    for site in sites:
        if site.role == 'none':
            continue
        logs = list(links_dir.glob(f'link_{site.name}_from_*.csv'))
        up[site.name] = any(len(log.read_bytes().splitlines()) > 1 for log in logs)
    return up


def _wait_up(supervisor: Supervisor, monitor: Progress, started: float,
             sites: list[SiteConfig], links_dir: pathlib.Path) -> None:
    """Wait until every site publishes (and its bridge delivers); raise if it never does."""
    while True:
        supervisor.check_alive()
        up = monitor.site_up() if monitor.watching else _links_up(sites, links_dir)
        if all(up.values()):
            return
        if time.monotonic() - started > STARTUP_TIMEOUT_S:
            down = [site for site, ok in up.items() if not ok]
            raise ExperimentError(
                f'sites {down} not up after {STARTUP_TIMEOUT_S:.0f} s (no states, or no '
                f'remote states through the bridge); see the logs in {supervisor.log_dir}')
        time.sleep(0.1)


def main(argv: list[str] | None = None) -> int:
    """Command-line entry point."""
    parser = argparse.ArgumentParser(
        prog='experiment', formatter_class=argparse.RawDescriptionHelpFormatter,
        description="Run one of the paper's experiments on this machine and analyse it.",
        epilog=__doc__.split('\n', 2)[2].replace('``', ''))
    parser.add_argument('experiment', nargs='?', default='2',
                        choices=('1', '2', '3', 'netem', 'sweep'),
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
    parser.add_argument('--delays-ms', default='0,100,250,500', help='sweep: delays')
    parser.add_argument('--losses-percent', default='0,5,15', help='sweep: losses')
    parser.add_argument('--ucla-testbed', choices=('virtual', 'tracked', 'microcar'),
                        default=None,
                        help='experiments 1-3: UCLA as fleet_sim, as fleet_sim seen by the real '
                             'tracker (synthetic camera), or the micro-car driver against '
                             'fake cars (default: microcar for 3, else virtual)')
    parser.add_argument('--uc-testbed', choices=('virtual', 'khepera3'), default='virtual',
                        help='experiments 2 and 3: UC as fleet_sim (default) or the real '
                             'Khepera III driver against fake Player servers')
    parser.add_argument('--no-progress', action='store_true', help='no progress line')
    args = parser.parse_args(argv)
    out = args.out or default_run_dir(args.experiment)
    try:
        if args.experiment in ('1', '2', '3'):
            duration = DEFAULT_DURATION_S if args.duration is None else args.duration
            sites = experiment_sites(args.experiment, args.domain_base, free_tcp_port(),
                                     uc_testbed=args.uc_testbed,
                                     ucla_testbed=args.ucla_testbed)
            run_sites(sites, out, duration, experiment=args.experiment,
                      progress=not args.no_progress)
        else:
            from swarm_experiments import netem
            if args.experiment == 'netem':
                duration = DEFAULT_DURATION_S if args.duration is None else args.duration
                netem.run_netem(out, duration, args.domain_base, args.delay_ms,
                                args.jitter_ms, args.loss_percent,
                                progress=not args.no_progress)
            else:
                duration = 30.0 if args.duration is None else args.duration
                points = netem.run_sweep(
                    out, duration, args.domain_base,
                    [float(d) for d in args.delays_ms.split(',')],
                    [float(x) for x in args.losses_percent.split(',')],
                    progress=not args.no_progress)
                plot_sweep(points, out / 'sweep.png')
                print(f'experiment: sweep figure {out / "sweep.png"}')
    except (ExperimentError, PlanError) as error:
        print(f'\nexperiment: {error}', file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        return 130
    return 0


if __name__ == '__main__':
    sys.exit(main())
