"""The Foxglove layout: the installed file is the generated one, its topics are served."""

from __future__ import annotations

import json
import pathlib
import re

import pytest
from swarm_viz.layout import build_layout, DEFAULT_SITES, main
from swarm_viz.outlet import PLOT_CHANNELS, plot_topic, scene_topic
from swarm_viz.plots import CONTROLLER_STATUS, DELAY_BATCH_FIELD, LINK_STATS, MATRIX_DELAY

LAYOUT_FILE = pathlib.Path(__file__).resolve().parents[1] / 'layouts' / 'live_view.json'
BATCHED = tuple(f'{DELAY_BATCH_FIELD}[:].{name}' for name in MATRIX_DELAY.names)
FIELDS = {'link_stats': LINK_STATS.names, 'controller_status': CONTROLLER_STATUS.names,
          'states': BATCHED, 'remote/states': BATCHED}


def panels(content):
    if content['type'] == 'panel':
        yield content
    else:
        for item in content['items']:
            yield from panels(item['content'])


def test_the_layout_file_is_the_generated_layout_of_ucla_and_uc():
    assert LAYOUT_FILE.read_text() == build_layout(DEFAULT_SITES), \
        'layouts/live_view.json is stale: python -m swarm_viz.layout --out layouts/live_view.json'


def test_the_3d_panel_shows_every_sites_scene_and_every_plotted_field_is_served():
    layout = json.loads(build_layout(['ucla', 'uc', 'eth']))
    found = list(panels(layout['content']))
    [scene] = [p for p in found if p['panelType'] == 'ThreeDee']
    assert scene['config']['topics'] == {scene_topic(s): {'visible': True}
                                         for s in ('ucla', 'uc', 'eth')}
    plots = [p for p in found if p['panelType'] == 'Plot']
    assert len(plots) == 4
    served = {plot_topic(site, kind): FIELDS[kind]
              for site in ('ucla', 'uc', 'eth') for kind in PLOT_CHANNELS}
    values = [series['value'] for plot in plots for series in plot['config']['paths']]
    assert any(v.startswith('/eth/') for v in values)
    for value in values:
        topic, field = re.fullmatch(r'(/[\w/]+)\.(.+)', value).groups()
        assert field in served[topic], value


def test_the_command_writes_a_layout_for_other_sites(tmp_path, capsys):
    out = tmp_path / 'lab.json'
    assert main(['--sites', 'eth', 'kth', '--centre', '0', '0', '--out', str(out)]) == 0
    layout = json.loads(out.read_text())
    [scene] = [p for p in panels(layout['content']) if p['panelType'] == 'ThreeDee']
    assert set(scene['config']['topics']) == {'/eth/viz/scene', '/kth/viz/scene'}
    assert scene['config']['cameraState']['targetOffset'] == [0.0, 0.0, 0.0]
    assert main(['--sites', 'e t h']) == 1
    assert "live_view_layout: parameter sites: 'e t h' is not a site name" in \
        capsys.readouterr().err
    with pytest.raises(SystemExit) as usage:
        main(['--centre', '1'])
    assert usage.value.code == 2
