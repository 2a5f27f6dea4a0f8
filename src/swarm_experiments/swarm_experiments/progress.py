"""The runner's progress line, and the bar of a long run (a sweep: points done, time left).

The line: elapsed time, matrices each way, delay, swarm metrics; a sweep puts its bar in
front of it.

Pure module until ``use_ros``: then it watches each site over ROS (``monitor``, one rclpy
context per site domain, imported only then); sites in network namespaces are out of the
runner's DDS reach, and their progress comes from the bridges' delay logs.
"""

from __future__ import annotations

from collections.abc import Callable
import math
import pathlib
import shutil
import time
from typing import Any, TextIO

from swarm_experiments.errors import AnalysisError
from swarm_experiments.frames import merge_frame, swarm_metrics
from swarm_experiments.sites import SiteConfig
from swarm_msgs_py.errors import LinkLogError
from swarm_msgs_py.link_log import parse_link_log_name, read_link_log
from swarm_msgs_py.state_matrix import SiteStates


def received_counts(links_dir: pathlib.Path) -> dict[tuple[str, str], int]:
    """Matrices received per ``(site, peer)``, from the delay logs in ``links_dir``."""
    counts = {}
    for path in sorted(links_dir.glob('link_*_from_*.csv')):
        try:
            counts[parse_link_log_name(path)] = len(read_link_log(path))
        except LinkLogError as error:
            raise AnalysisError(str(error)) from None
    return counts


def format_duration(seconds: float) -> str:
    """Return a duration a person reads at a glance: ``42 s``, ``3 min 05 s``, ``1 h 02 min``."""
    if not math.isfinite(seconds) or seconds < 0:
        raise ValueError(f'not a duration: {seconds!r} s')
    whole = int(round(seconds))
    if whole < 60:
        return f'{whole} s'
    if whole < 3600:
        return f'{whole // 60} min {whole % 60:02d} s'
    return f'{whole // 3600} h {whole % 3600 // 60:02d} min'


def progress_bar(fraction: float, width: int = 20) -> str:
    """Return ``[#####---------------]`` filled to ``fraction`` (clamped to 0..1)."""
    filled = int(round(min(1.0, max(0.0, fraction)) * width))
    return '[' + '#' * filled + '-' * (width - filled) + ']'


def run_progress(done: int, total: int, current_elapsed_s: float, estimate_s: float,
                 unit: str = 'points') -> str:
    """Return the bar of a run of ``total`` parts: ``3/18 points [###---] 14 % | 9 min left``.

    Args:
        done: Parts finished.
        total: Parts in all.
        current_elapsed_s: How long the part under way has run, s (0 between parts).
        estimate_s: How long a part takes, s (the mean of those done, or a first guess).
        unit: What a part is called.

    """
    if total < 1 or not 0 <= done <= total or estimate_s <= 0:
        raise ValueError(f'bad progress: {done} of {total} {unit}, {estimate_s} s each')
    running = done < total
    current = min(1.0, current_elapsed_s / estimate_s) if running else 0.0
    left_s = (max(0.0, estimate_s - current_elapsed_s) + estimate_s * (total - done - 1)
              if running else 0.0)
    fraction = (done + current) / total
    shown = done + 1 if running else done
    return (f'{shown}/{total} {unit} {progress_bar(fraction)} {fraction * 100:3.0f} % | '
            + (f'about {format_duration(left_s)} left' if running else 'done'))


def run_clock(elapsed_s: float, duration_s: float, bar: bool = True) -> str:
    """Return one run's clock: ``[ 12.3/60 s] [##--------] 48 s left``.

    Without ``bar``: the first part only (a sweep's bar has the time left).
    """
    clock = f'[{elapsed_s:5.1f}/{duration_s:.0f} s]'
    if not bar:
        return clock
    fraction = elapsed_s / duration_s if duration_s > 0 else 1.0
    left_s = max(0.0, duration_s - elapsed_s)
    return f'{clock} {progress_bar(fraction, 10)} {format_duration(left_s)} left'


class Progress:
    """Watches the sites of a run and writes the progress line."""

    def __init__(self, sites: list[SiteConfig], stream: TextIO, use_ros: bool,
                 prefix: Callable[[], str] | None = None) -> None:
        """Watch ``sites`` (over ROS when ``use_ros``, else from the link CSVs).

        ``prefix`` gives text put in front of the line each time (a sweep's bar).
        """
        self.stream = stream
        self._prefix = prefix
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
        """Per site: its own states seen, and (with a bridge) every peer's states received."""
        up = {}
        for thread in self._monitors:
            own, remote, _ = thread.monitor.snapshot()
            site = next(s for s in self._sites if s.name == thread.monitor.site)
            up[site.name] = own is not None and (
                site.role == 'none' or set(site.peer_names) <= set(remote))
        return up

    def line(self, elapsed_s: float, duration_s: float, links_dir: pathlib.Path) -> str:
        """Return the progress text now."""
        # A sweep's prefix has the bar and the time left of the whole sweep.
        parts = [self._prefix()] if self._prefix is not None else []
        parts.append(run_clock(elapsed_s, duration_s, bar=self._prefix is None))
        if not self._monitors:
            for (site, peer), count in received_counts(links_dir).items():
                parts.append(f'{peer}->{site} {count} rx')
            return ' | '.join(parts)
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
