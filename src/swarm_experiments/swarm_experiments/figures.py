"""The paper's figures of a run, as PNG files (matplotlib, no display needed).

Pure module (no rclpy). The swarm figures are ``swarm_control.figures``' (UCLA robots blue,
UC red, the leader a black cross, its path grey), fed from the recorded run; the delay and
sweep figures are drawn here.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
import pathlib
from typing import Any

import matplotlib

matplotlib.use('Agg')

import matplotlib.pyplot as plt  # noqa: E402  (the backend must be chosen first)
import numpy as np  # noqa: E402

from swarm_control import figures as control_figures  # noqa: E402

from swarm_experiments.analysis import Run  # noqa: E402
from swarm_experiments.errors import AnalysisError  # noqa: E402
from swarm_experiments.frames import trajectories  # noqa: E402
from swarm_experiments.sweep import sweep_series  # noqa: E402


METRIC_LABELS = {'leader_distance_mean': 'mean distance to the leader (m)',
                 'leader_distance_max': 'largest distance to the leader (m)',
                 'closest_pair': 'closest pair (m)', 'speed_std': 'speed spread (m/s)'}


def plot_snapshots(run: Run, path: pathlib.Path, count: int = 6,
                   arenas: Mapping[str, Any] | None = None) -> pathlib.Path:
    """Swarm snapshots at ``count`` instants spread over the run; return the PNG path.

    In the swarm frame; ``arenas``: each site's arena outline there (corners), drawn dashed.
    """
    rows = trajectories(run.frames)
    if rows is None:
        raise AnalysisError(f'{run.path}: no frame holds the whole swarm')
    instants = np.linspace(rows.times[0], rows.times[-1], count).tolist()
    return control_figures.plot_snapshots(
        rows.times, rows.positions, rows.sites, rows.leader_index,
        run.leader_path_in_swarm(), instants, path,
        title=f'Swarm following the leader, as {run.view.upper()} sees it (swarm frame)'
        if run.frame_maps else f'Swarm following the leader, as {run.view.upper()} sees it',
        arenas=arenas)


def plot_speeds(run: Run, path: pathlib.Path) -> pathlib.Path:
    """Speed magnitude of every robot over time; return the PNG path."""
    rows = trajectories(run.frames)
    if rows is None:
        raise AnalysisError(f'{run.path}: no frame holds the whole swarm')
    return control_figures.plot_speed_convergence(
        rows.times, rows.velocities, rows.sites, rows.leader_index, path,
        title='Convergence of the speed magnitudes')


def plot_delays(run: Run, path: pathlib.Path) -> pathlib.Path:
    """Transfer delay over time, one panel per receiving site; return the PNG path."""
    if not run.links:
        raise AnalysisError(f'{run.path}: no link log to draw')
    palette = control_figures.site_colors(sorted({link.peer for link in run.links}))
    fig, axes = plt.subplots(len(run.links), 1, figsize=(9, 2.8 * len(run.links)),
                             squeeze=False, sharex=True)
    start = min(int(link.recv_ns[0]) for link in run.links if link.recv_ns.size) \
        if any(link.recv_ns.size for link in run.links) else 0
    for ax, link in zip(axes[:, 0], run.links):
        if link.delay_s.size:
            ax.plot((link.recv_ns - start) / 1e9, link.delay_s * 1e3, '.', markersize=2,
                    color=palette[link.peer])
            ax.axhline(float(np.mean(link.delay_s)) * 1e3, color='black', linewidth=0.8,
                       label=f'mean {np.mean(link.delay_s) * 1e3:.2f} ms')
            ax.legend(loc='upper right', fontsize=8)
        ax.set_ylabel('delay (ms)')
        ax.set_title(f'{link.site.upper()} receiving from {link.peer.upper()}: '
                     f'{link.seq.size} matrices, {link.lost} lost')
        ax.grid(alpha=0.3)
    axes[-1, 0].set_xlabel('time (s)')
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def plot_delay_histograms(run: Run, path: pathlib.Path, bins: int = 40) -> pathlib.Path:
    """Histogram of the transfer delay, one panel per direction; return the PNG path."""
    links = [link for link in run.links if link.delay_s.size]
    if not links:
        raise AnalysisError(f'{run.path}: no delay logged on any link')
    palette = control_figures.site_colors(sorted({link.peer for link in links}))
    fig, axes = plt.subplots(1, len(links), figsize=(4.5 * len(links), 3.2), squeeze=False)
    for ax, link in zip(axes[0], links):
        ax.hist(link.delay_s * 1e3, bins=bins, color=palette[link.peer], alpha=0.8)
        ax.set_xlabel('delay (ms)')
        ax.set_ylabel('matrices')
        ax.set_title(f'{link.peer.upper()} to {link.site.upper()}: p50 '
                     f'{np.percentile(link.delay_s, 50) * 1e3:.2f} ms, p95 '
                     f'{np.percentile(link.delay_s, 95) * 1e3:.2f} ms', fontsize=9)
        ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def plot_sweep(points: Sequence[Mapping[str, Any]], path: pathlib.Path,
               metric: str = 'leader_distance_mean') -> pathlib.Path:
    """Cohesion, speed spread, speed ratio and contacts against delay; return the PNG path.

    One line per loss rate; a failed point is a cross on the panel's floor labelled
    ``failed`` (its reason is in sweep.json), never left out. Without contacts in any
    point's bags the last panel shows the settled closest pair instead.

    Args:
        points: ``sweep.sweep_point`` dicts (``delay_ms``, ``loss_percent``, ``status``,
            ``settled``, ``speed_ratio``, ``contacts``).
        path: PNG to write.
        metric: The first panel's settled metric (default: mean follower distance to the
            leader, m).

    """
    recorded = any(p.get('contacts') for p in points)
    panels = ((metric, METRIC_LABELS.get(metric, metric.replace('_', ' '))),
              ('speed_std', 'speed spread (m/s)'),
              ('speed_ratio', "followers' mean speed / leader's"),
              ('contacts', 'body contacts') if recorded else
              ('closest_pair', 'closest pair (m; contacts not recorded)'))
    fig, axes = plt.subplots(2, 2, figsize=(11, 7.5))
    colors = plt.rcParams['axes.prop_cycle'].by_key()['color']
    any_failed = False
    delays = [float(p['delay_ms']) for p in points]
    low, high = (min(delays), max(delays)) if delays else (0.0, 1.0)
    span = high - low or 100.0
    for ax, (key, label) in zip(axes.flat, panels):
        for k, (loss, (delays, values, failed)) in enumerate(sweep_series(points, key).items()):
            color = colors[k % len(colors)]
            ax.plot(delays, [np.nan if v is None else v for v in values], 'o-', color=color,
                    label=f'loss {loss:g} %')
            if failed:
                any_failed = True
                # On the floor of the panel (axes coordinates in y), whatever the data range.
                floor = ax.get_xaxis_transform()
                ax.plot(failed, [0.04] * len(failed), 'X', color=color, markersize=11,
                        markeredgecolor='black', transform=floor)
                for delay in failed:
                    ax.annotate('failed', (delay, 0.04), xycoords=floor, xytext=(0, 9),
                                textcoords='offset points', ha='center', fontsize=7,
                                color=color)
        ax.set_ylabel(label)
        # Every panel spans every delay, even one where no point has a value.
        ax.set_xlim(low - 0.05 * span, high + 0.05 * span)
        ax.set_xlabel('one-way delay (ms)')
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    fig.suptitle('Swarm cohesion as the link degrades'
                 + (' (X: the point failed; reason in sweep.json)' if any_failed else ''))
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
