"""The Foxglove layout of live_view (a 3D scene and plots), and ``live_view_layout``.

Pure module: foxglove-sdk's layout types, no rclpy. ``build_layout(sites)`` returns the
layout's JSON for those sites: the 3D panel showing every site's scene from above, and plots
of the link delay (p50, p95, last), the age of received matrices, the link's losses and state,
and the controller's status. The package's ``layouts/live_view.json`` is
``build_layout(('ucla', 'uc'))``; ``live_view_layout --sites A B ...`` writes one for other
sites. Import it in Foxglove with Layouts > Import from file.
"""

from __future__ import annotations

import argparse
from collections.abc import Sequence
import json
import pathlib
import sys

import foxglove.layouts as fl
from swarm_viz.errors import VizError
from swarm_viz.outlet import plot_topic, scene_topic
from swarm_viz.plots import DELAY_BATCH_FIELD
from swarm_viz.view import check_sites

DEFAULT_SITES = ('ucla', 'uc')
# The controller's default arena is [0, 3] x [0, 3] m: look at its middle from above.
DEFAULT_CENTRE = (1.5, 1.5)
VIEW_DISTANCE_M = 6.0
PLOT_WINDOW_S = 60.0


def build_layout(sites: Sequence[str], centre: tuple[float, float] = DEFAULT_CENTRE) -> str:
    """Return the layout JSON (indented, newline at the end) for ``sites``."""
    sites = check_sites(sites)
    scene = fl.ThreeDeePanel(title='swarm', config=fl.ThreeDeeConfig(
        follow_tf='arena', fixed_frame='arena', follow_mode='follow-none',
        camera_state=fl.ThreeDeeCameraState(perspective=False, distance=VIEW_DISTANCE_M,
                                            target_offset=(centre[0], centre[1], 0.0)),
        topics={scene_topic(site): fl.BaseRendererSceneUpdateTopicSettings(visible=True)
                for site in sites}))
    plots = [
        _plot('link delay, s', [(site, 'link_stats', field, label)
                                for site in sites
                                for field, label in (('delay_p50', 'p50'), ('delay_p95', 'p95'),
                                                     ('delay_last', 'last'))]),
        _plot('matrix age at reception, s', [
            (site, kind, f'{DELAY_BATCH_FIELD}[:].delay_s', label) for site in sites
            for kind, label in (('states', 'states'), ('remote/states', 'remote/states'))]),
        _plot('link: lost, connected', [
            (site, 'link_stats', field, field) for site in sites
            for field in ('lost', 'connected')]),
        _plot('controller', [
            (site, 'controller_status', field, field) for site in sites
            for field in ('local_robots', 'remote_robots', 'leader_known', 'skipped_steps')]),
    ]
    layout = fl.Layout(content=fl.SplitContainer(direction='row', items=[
        fl.SplitItem(proportion=3, content=scene),
        fl.SplitItem(proportion=2, content=fl.SplitContainer(
            direction='column', items=[fl.SplitItem(content=plot) for plot in plots]))]))
    return json.dumps(json.loads(layout.to_json()), indent=2) + '\n'


def _plot(title: str, series: Sequence[tuple[str, str, str, str]]) -> fl.PlotPanel:
    return fl.PlotPanel(title=title, config=fl.PlotConfig(
        paths=[fl.PlotSeries(value=f'{plot_topic(site, kind)}.{field}',
                             label=f'{site} {label}', timestamp_method='receiveTime')
               for site, kind, field, label in series],
        show_legend=True, legend_display='top', time_window_mode='sliding',
        following_view_width=PLOT_WINDOW_S))


def main(argv: Sequence[str] | None = None) -> int:
    """Write the live-view layout for the given sites (to stdout or ``--out``)."""
    parser = argparse.ArgumentParser(
        prog='live_view_layout', description='Write the Foxglove layout of live_view.')
    parser.add_argument('--sites', nargs='+', default=list(DEFAULT_SITES),
                        help="sites, as in live_view's sites parameter (default: ucla uc)")
    parser.add_argument('--centre', nargs=2, type=float, default=list(DEFAULT_CENTRE),
                        metavar=('X', 'Y'), help='point the view looks at, m (default: 1.5 1.5)')
    parser.add_argument('--out', type=pathlib.Path, help='file to write (default: stdout)')
    options = parser.parse_args(argv)
    try:
        text = build_layout(options.sites, (options.centre[0], options.centre[1]))
        if options.out is None:
            sys.stdout.write(text)
        else:
            options.out.write_text(text)
    except (VizError, OSError) as error:
        print(f'{parser.prog}: {error}', file=sys.stderr)
        return 1
    return 0


if __name__ == '__main__':
    sys.exit(main())
