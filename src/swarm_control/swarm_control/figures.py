"""The paper's figures as PNG files, with matplotlib's Agg backend (no display needed).

Pure module: arrays in, files out. ``plot_snapshots`` draws the swarm following the leader on
its path at several instants (UCLA robots blue, UC robots red, other sites in further colours,
the leader a black cross, the leader's path grey); ``plot_speed_convergence`` draws every
robot's speed over time. The signatures are part of the package's public interface (README).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
import math
import pathlib

import matplotlib
matplotlib.use('Agg')
import matplotlib.pyplot as plt  # noqa: E402, I100 (the backend must be chosen first)
import numpy as np  # noqa: E402
import numpy.typing as npt  # noqa: E402
from swarm_control.errors import FigureError  # noqa: E402

FloatArray = npt.NDArray[np.float64]

SITE_COLORS: dict[str, str] = {'ucla': 'blue', 'uc': 'red'}
_EXTRA_COLORS = ('green', 'orange', 'purple', 'brown', 'magenta', 'olive')


def site_colors(sites: Sequence[str], colors: Mapping[str, str] | None = None
                ) -> dict[str, str]:
    """Return a colour per distinct site: ``colors``, then SITE_COLORS, then further colours."""
    chosen = {**SITE_COLORS, **(colors or {})}
    extra = iter(_EXTRA_COLORS)
    result: dict[str, str] = {}
    for site in dict.fromkeys(sites):
        result[site] = chosen[site] if site in chosen else next(extra, 'grey')
    return result


def _check(times: FloatArray, trajectories: FloatArray, sites: Sequence[str]) -> None:
    if trajectories.ndim != 3 or trajectories.shape[2] != 2:
        raise FigureError(f'trajectories must have shape (S, N, 2), got {trajectories.shape}')
    if times.shape != (trajectories.shape[0],):
        raise FigureError(f'{times.shape[0]} times for {trajectories.shape[0]} samples')
    if len(sites) != trajectories.shape[1]:
        raise FigureError(f'{len(sites)} site labels for {trajectories.shape[1]} robots')


def plot_snapshots(times: FloatArray, positions: FloatArray, sites: Sequence[str],
                   leader_index: int | None, path_outline: FloatArray | None,
                   snapshot_times: Sequence[float], out_path: str | pathlib.Path, *,
                   colors: Mapping[str, str] | None = None, units: str = 'm',
                   title: str = 'Swarm following the leader',
                   arenas: Mapping[str, FloatArray] | None = None) -> pathlib.Path:
    """Draw the swarm at several instants, one subplot each, and save a PNG.

    Args:
        times: Sample times, shape (S,), seconds (or model time).
        positions: Positions over time, shape (S, N, 2), in ``units``.
        sites: Site of each robot, length N (the leader's entry is not used).
        leader_index: Row of the leader, or None.
        path_outline: The leader's path as points (K, 2), drawn grey, or None.
        snapshot_times: Instants to draw; each uses the nearest sample.
        out_path: The PNG to write (parent directories are created).
        colors: Site colours overriding SITE_COLORS.
        units: Axis unit label.
        title: Figure title.
        arenas: Each site's arena outline (corners, (4, 2)) in the drawn frame, drawn
            dashed in the site's colour; None: no outlines.

    Returns:
        The path of the PNG written.

    """
    _check(times, positions, sites)
    if not snapshot_times:
        raise FigureError('no snapshot times given')
    palette = site_colors([s for k, s in enumerate(sites) if k != leader_index], colors)
    columns = min(len(snapshot_times), 3)
    rows = math.ceil(len(snapshot_times) / columns)
    figure, axes = plt.subplots(rows, columns, figsize=(4.2 * columns, 4.0 * rows),
                                squeeze=False)
    everything = positions.reshape(-1, 2)
    if path_outline is not None and len(path_outline):
        everything = np.vstack((everything, path_outline))
    outlines = {site: np.asarray(corners, dtype=np.float64).reshape(-1, 2)
                for site, corners in (arenas or {}).items()}
    if outlines:
        everything = np.vstack((everything, *outlines.values()))
    low, high = everything.min(axis=0), everything.max(axis=0)
    margin = 0.05 * float(max(high - low)) + 1e-9
    for axis, wanted in zip(axes.flat, snapshot_times):
        k = int(np.argmin(np.abs(times - wanted)))
        if path_outline is not None:
            axis.plot(path_outline[:, 0], path_outline[:, 1], color='grey', lw=1.0)
        for site, corners in outlines.items():
            closed = np.vstack((corners, corners[:1]))
            axis.plot(closed[:, 0], closed[:, 1], linestyle='--', lw=0.8,
                      color=palette.get(site, 'grey'))
        for site, color in palette.items():
            rows_of_site = [i for i, s in enumerate(sites) if s == site and i != leader_index]
            axis.scatter(positions[k, rows_of_site, 0], positions[k, rows_of_site, 1], s=18,
                         color=color, label=site)
        if leader_index is not None:
            axis.scatter(*positions[k, leader_index], marker='x', s=70, color='black',
                         linewidths=2.0, label='leader')
        axis.set_title(f't = {times[k]:.1f} s')
        axis.set_xlim(low[0] - margin, high[0] + margin)
        axis.set_ylim(low[1] - margin, high[1] + margin)
        axis.set_aspect('equal')
        axis.set_xlabel(f'x ({units})')
        axis.set_ylabel(f'y ({units})')
    for axis in list(axes.flat)[len(snapshot_times):]:
        axis.set_visible(False)
    axes.flat[0].legend(loc='best', fontsize='small')
    figure.suptitle(title)
    figure.tight_layout()
    return _save(figure, out_path)


def plot_speed_convergence(times: FloatArray, velocities: FloatArray, sites: Sequence[str],
                           leader_index: int | None, out_path: str | pathlib.Path, *,
                           colors: Mapping[str, str] | None = None, units: str = 'm/s',
                           title: str = 'Convergence of the speeds') -> pathlib.Path:
    """Draw every robot's speed |v| over time (the leader black, dashed) and save a PNG.

    Args:
        times: Sample times, shape (S,), seconds (or model time).
        velocities: Velocities over time, shape (S, N, 2), in ``units``.
        sites: Site of each robot, length N.
        leader_index: Row of the leader, or None.
        out_path: The PNG to write (parent directories are created).
        colors: Site colours overriding SITE_COLORS.
        units: Speed unit label.
        title: Figure title.

    Returns:
        The path of the PNG written.

    """
    _check(times, velocities, sites)
    palette = site_colors([s for k, s in enumerate(sites) if k != leader_index], colors)
    speeds = np.hypot(velocities[..., 0], velocities[..., 1])
    figure, axis = plt.subplots(figsize=(7.0, 4.0))
    labelled: set[str] = set()
    for i, site in enumerate(sites):
        if i == leader_index:
            continue
        axis.plot(times, speeds[:, i], color=palette[site], lw=0.8, alpha=0.8,
                  label=None if site in labelled else site)
        labelled.add(site)
    if leader_index is not None:
        axis.plot(times, speeds[:, leader_index], color='black', lw=1.5, ls='--',
                  label='leader')
    axis.set_xlabel('t (s)')
    axis.set_ylabel(f'speed ({units})')
    axis.set_title(title)
    axis.legend(loc='best', fontsize='small')
    axis.grid(alpha=0.3)
    figure.tight_layout()
    return _save(figure, out_path)


def _save(figure: plt.Figure, out_path: str | pathlib.Path) -> pathlib.Path:
    path = pathlib.Path(out_path)
    path.parent.mkdir(parents=True, exist_ok=True)
    try:
        figure.savefig(path, dpi=110)
    finally:
        plt.close(figure)
    return path
