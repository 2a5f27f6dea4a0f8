"""The run report: ``report.html``, one self-contained page of what happened in a run.

Pure module (no rclpy, no matplotlib). The page needs no network: the figures are embedded as
``data:`` URIs, the style and the script are inline, and the swarm over time is embedded JSON
that an inline script draws as SVG under a time slider. Sections (element ids): ``summary``
(the summary table), ``snapshots``, ``replay`` (the slider), ``speeds``, ``delays`` (delay over
time and its histogram per direction), ``commands`` (what the runner started, from run.json)
and ``problems`` (rejected messages, losses, reconnections, contacts, figures not made).
"""

from __future__ import annotations

import base64
from collections.abc import Mapping, Sequence
import html
import json
import math
from typing import Any

import numpy as np
from swarm_experiments.frames import FloatArray, Trajectories

# Frames of the replay at most (the page stays small: ~21 robots x 400 frames is ~100 kB).
MAX_REPLAY_FRAMES = 400
# Rejected messages listed one by one at most; the rest are counted.
MAX_LISTED_REJECTIONS = 50

FIGURE_CAPTIONS = {
    'snapshots': 'The swarm at six instants (the leader a black cross, its path grey).',
    'speeds': "Convergence of every robot's speed magnitude.",
    'delay': 'Transfer delay over time, one panel per receiving site.',
    'delay_histogram': 'Histogram of the transfer delay, one panel per direction.',
}

_STYLE = """
body { font-family: sans-serif; margin: 1.5em auto; max-width: 1100px; color: #222; }
h1 { font-size: 1.5em; } h2 { border-bottom: 1px solid #ccc; padding-bottom: 0.2em; }
table { border-collapse: collapse; margin: 0.5em 0 1em; }
th, td { border: 1px solid #ccc; padding: 0.2em 0.6em; text-align: right; }
th:first-child, td:first-child { text-align: left; }
img { max-width: 100%; }
pre { background: #f4f4f4; padding: 0.6em; font-size: 0.85em; white-space: pre-wrap;
      overflow-wrap: anywhere; }
.bad { color: #b00; } .ok { color: #070; } .note { color: #666; }
#replay-svg { width: 600px; height: 600px; border: 1px solid #ccc; background: #fff; }
#replay-controls { margin: 0.5em 0; } #replay-slider { width: 480px; vertical-align: middle; }
"""

# Draws the embedded swarm (JSON in #replay-data) as SVG; the slider picks the frame.
_SCRIPT = """
(function () {
  'use strict';
  const data = JSON.parse(document.getElementById('replay-data').textContent);
  const svg = document.getElementById('replay-svg');
  const slider = document.getElementById('replay-slider');
  const label = document.getElementById('replay-time');
  const play = document.getElementById('replay-play');
  const NS = 'http://www.w3.org/2000/svg';
  const [x0, y0, x1, y1] = data.bounds;
  svg.setAttribute('viewBox', [x0, -y1, x1 - x0, y1 - y0].join(' '));
  const scale = Math.max(x1 - x0, y1 - y0);
  function element(name, attributes) {
    const node = document.createElementNS(NS, name);
    for (const key in attributes) { node.setAttribute(key, attributes[key]); }
    svg.appendChild(node);
    return node;
  }
  element('rect', {x: data.arena[0], y: -data.arena[3], width: data.arena[2] - data.arena[0],
                   height: data.arena[3] - data.arena[1], fill: 'none', stroke: '#999',
                   'stroke-width': scale / 300});
  if (data.path.length > 1) {
    element('polyline', {points: data.path.map(p => p[0] + ',' + (-p[1])).join(' '),
                         fill: 'none', stroke: '#aaa', 'stroke-width': scale / 200});
  }
  const bodies = data.sites.map(function (site, k) {
    if (k === data.leader) {
      return element('path', {stroke: 'black', 'stroke-width': scale / 120, fill: 'none'});
    }
    return element('circle', {r: scale / 80, fill: data.colors[site] || 'grey',
                              'fill-opacity': 0.8});
  });
  function draw(index) {
    const frame = data.positions[index];
    bodies.forEach(function (body, k) {
      const x = frame[k][0], y = -frame[k][1];
      if (k === data.leader) {
        const d = scale / 50;
        body.setAttribute('d', 'M' + (x - d) + ',' + (y - d) + 'L' + (x + d) + ',' + (y + d) +
                          'M' + (x - d) + ',' + (y + d) + 'L' + (x + d) + ',' + (y - d));
      } else {
        body.setAttribute('cx', x);
        body.setAttribute('cy', y);
      }
    });
    label.textContent = data.times[index].toFixed(1) + ' s';
  }
  slider.max = data.times.length - 1;
  slider.addEventListener('input', function () { draw(Number(slider.value)); });
  let timer = null;
  play.addEventListener('click', function () {
    if (timer !== null) { clearInterval(timer); timer = null; play.textContent = 'play'; return; }
    play.textContent = 'pause';
    timer = setInterval(function () {
      slider.value = (Number(slider.value) + 1) % data.times.length;
      draw(Number(slider.value));
    }, 50);
  });
  draw(0);
})();
"""


def replay_data(rows: Trajectories, leader_path: FloatArray | None,
                colors: Mapping[str, str], arena: Sequence[float] = (0.0, 0.0, 3.0, 3.0),
                max_frames: int = MAX_REPLAY_FRAMES) -> dict[str, Any]:
    """Return the swarm over time as the page's JSON (at most ``max_frames`` frames).

    Args:
        rows: The swarm as fixed rows (``frames.trajectories``).
        leader_path: The leader's planned path (K, 2), m, or None.
        colors: A colour per site (CSS names or ``#rrggbb``).
        arena: ``(x_min, y_min, x_max, y_max)``, m, drawn as the outline.
        max_frames: Frames kept, evenly spread over the run.

    """
    picked = np.unique(np.linspace(0, rows.times.size - 1,
                                   min(max_frames, rows.times.size)).round().astype(int))
    positions = rows.positions[picked]
    path = (np.zeros((0, 2)) if leader_path is None else leader_path)
    # Drawn area: the arena and everything that moved, with a margin.
    extent = np.concatenate([positions.reshape(-1, 2), path,
                             np.array([arena[:2], arena[2:]], dtype=np.float64)])
    low, high = extent.min(axis=0) - 0.1, extent.max(axis=0) + 0.1
    return {
        'times': [round(float(t), 3) for t in rows.times[picked]],
        'sites': list(rows.sites),
        'ids': [int(i) for i in rows.ids],
        'leader': rows.leader_index,
        'colors': {site: colors[site] for site in dict.fromkeys(rows.sites)},
        'positions': np.round(positions, 3).tolist(),
        'path': np.round(path, 3).tolist(),
        'arena': [float(v) for v in arena],
        'bounds': [round(float(v), 3) for v in (*low, *high)],
    }


def png_data_uri(png: bytes) -> str:
    """Return ``png`` as a ``data:image/png;base64,...`` URI."""
    return 'data:image/png;base64,' + base64.b64encode(png).decode('ascii')


def _text(value: Any) -> str:
    return html.escape(str(value))


def _number(value: Any, scale: float = 1.0, digits: int = 3) -> str:
    if value is None or (isinstance(value, float) and not math.isfinite(value)):
        return 'n/a'
    if isinstance(value, bool) or isinstance(value, int) and scale == 1.0:
        return str(value)
    return f'{float(value) * scale:.{digits}f}'


def _table(header: Sequence[str] | None, rows: Sequence[Sequence[str]]) -> str:
    """Return a table of ``rows`` (cells already HTML), under ``header`` when given."""
    head = '' if header is None else \
        '<tr>' + ''.join(f'<th>{_text(h)}</th>' for h in header) + '</tr>'
    body = ''.join('<tr>' + ''.join(f'<td>{cell}</td>' for cell in row) + '</tr>'
                   for row in rows)
    return f'<table>{head}{body}</table>'


METRIC_ROWS = (('robots', 'robots', ''), ('speed_mean', "followers' mean speed", 'm/s'),
               ('leader_speed', "leader's speed", 'm/s'), ('speed_std', 'speed spread', 'm/s'),
               ('speed_range', 'speed range', 'm/s'),
               ('leader_distance_mean', 'mean distance to the leader', 'm'),
               ('leader_distance_max', 'largest distance to the leader', 'm'),
               ('closest_pair', 'closest pair', 'm'))


def _summary_section(summary: Mapping[str, Any]) -> str:
    experiment = summary.get('experiment') or {}
    facts = [('run', _text(summary.get('run', '?'))),
             ('experiment', _text(experiment.get('experiment', 'unknown (no run.json)'))),
             ('started (UTC)', _text(experiment.get('started_utc', 'unknown'))),
             ('analysed length', f'{_number(summary.get("duration_s"), digits=1)} s'),
             ('seen from', _text(summary.get('view', '?'))),
             ('robots per site', _text(', '.join(
                 f'{site} {n}' for site, n in summary.get('robots_per_site', {}).items())))]
    impairment = experiment.get('impairment')
    if impairment:
        facts.append(('impairment', _text(
            f'delay {impairment.get("delay_ms")} ms, jitter {impairment.get("jitter_ms")} ms, '
            f'loss {impairment.get("loss_percent")} % each way')))
    parts = ['<h2>Summary</h2>', _table(None, facts)]
    final, settled = summary.get('final', {}), summary.get('settled', {})
    parts.append(_table(
        ('swarm metric', 'final', 'settled (last 5 s)', 'unit'),
        [(_text(label), _number(final.get(key)), _number(settled.get(key)), unit)
         for key, label, unit in METRIC_ROWS]))
    delay = summary.get('delay', {})
    if delay:
        parts.append(_table(
            ('direction', 'sent', 'received', 'lost', 'duplicates', 'mean ms', 'p50 ms',
             'p95 ms', 'max ms'),
            [(_text(direction), _number(e.get('sent')), _number(e.get('received')),
              _number(e.get('lost')), _number(e.get('duplicates')),
              *(_number(e.get(k), 1e3, 2) for k in ('mean_s', 'p50_s', 'p95_s', 'max_s')))
             for direction, e in delay.items()]))
    else:
        parts.append('<p class="note">No link logs: no bridge in this run.</p>')
    relay = summary.get('relay')
    if relay:
        parts.append(_table(('relay direction', 'counts'),
                            [(_text(d), _text(json.dumps(c))) for d, c in relay.items()]))
    return '<section id="summary">' + ''.join(parts) + '</section>'


def _figure(name: str, figures: Mapping[str, bytes], not_made: Mapping[str, str]) -> str:
    caption = FIGURE_CAPTIONS.get(name, name)
    if name in figures:
        return (f'<figure><img alt="{_text(name)}" src="{png_data_uri(figures[name])}">'
                f'<figcaption>{_text(caption)}</figcaption></figure>')
    reason = not_made.get(name, 'not made')
    return f'<p class="note">{_text(caption)} Not made: {_text(reason)}</p>'


def _replay_section(replay: Mapping[str, Any] | None) -> str:
    if replay is None:
        return ('<section id="replay"><h2>Replay</h2><p class="note">No frame holds the whole '
                'swarm: nothing to replay.</p></section>')
    payload = json.dumps(replay, separators=(',', ':')).replace('</', '<\\/')
    return (
        '<section id="replay"><h2>Replay</h2>'
        '<p class="note">The swarm as the viewing site saw it; drag the slider or press play.'
        '</p><div id="replay-controls"><button id="replay-play" type="button">play</button> '
        '<input id="replay-slider" type="range" min="0" max="0" value="0" step="1"> '
        '<span id="replay-time"></span></div>'
        '<svg id="replay-svg"></svg>'
        f'<script type="application/json" id="replay-data">{payload}</script>'
        f'<script>{_SCRIPT}</script></section>')


def _commands_section(summary: Mapping[str, Any]) -> str:
    experiment = summary.get('experiment')
    parts = ['<h2>Command lines</h2>']
    if not experiment or not experiment.get('processes'):
        parts.append('<p class="note">run.json holds no command lines (this run was not '
                     'started by the experiment runner).</p>')
    else:
        for site, lines in experiment['processes'].items():
            parts.append(f'<h3>{_text(site)}</h3><pre>'
                         + '\n'.join(_text(line) for line in lines) + '</pre>')
    return '<section id="commands">' + ''.join(parts) + '</section>'


def problems(summary: Mapping[str, Any]) -> list[str]:
    """Return what went wrong in the run, one sentence each (empty: nothing seen)."""
    found = []
    error = (summary.get('experiment') or {}).get('error')
    if error:
        found.append(f'the run failed: {error}')
    for site, rejected in summary.get('rejected_messages', {}).items():
        found.append(f'{site}: {len(rejected)} messages rejected (failed validation)')
    for direction, entry in summary.get('delay', {}).items():
        if entry.get('lost'):
            found.append(f'{direction}: {entry["lost"]} matrices lost')
        if entry.get('duplicates'):
            found.append(f'{direction}: {entry["duplicates"]} matrices received twice')
        stats = entry.get('bridge_stats') or {}
        if (stats.get('connects') or 0) > 1:
            found.append(f'{direction}: the link reconnected {stats["connects"] - 1} times')
        if stats and stats.get('connected') is False:
            found.append(f'{direction}: the link was down at the end')
    for site, contacts in (summary.get('contacts') or {}).items():
        if int(contacts.get('contacts', '0') or 0):
            found.append(f'{site}: {contacts["contacts"]} body contacts '
                         f'({contacts.get("pair_contacts", "?")} between robots, '
                         f'{contacts.get("wall_contacts", "?")} with walls)')
    for site, clearance in (summary.get('clearance') or {}).items():
        if clearance.get('contacts'):
            found.append(f'{site}: {clearance["contacts"]} times two robots\' bodies '
                         f'({clearance["footprint"]}) touched in the '
                         'tracked states')
    for name, reason in summary.get('figures_not_made', {}).items():
        found.append(f'figure {name} not made: {reason}')
    return found


def _problems_section(summary: Mapping[str, Any]) -> str:
    parts = ['<h2>What went wrong</h2>']
    found = problems(summary)
    if found:
        parts.append('<ul>' + ''.join(f'<li class="bad">{_text(p)}</li>' for p in found)
                     + '</ul>')
    else:
        parts.append('<p class="ok">Nothing: no rejected message, loss, reconnection or '
                     'contact recorded.</p>')
    connects = [(direction, (entry.get('bridge_stats') or {}).get('connects'))
                for direction, entry in summary.get('delay', {}).items()]
    if connects:
        parts.append(_table(('direction', 'connections (bridge link_stats)'),
                            [(_text(d), _number(c)) for d, c in connects]))
    contacts = summary.get('contacts')
    if contacts:
        keys = ('contacts', 'pair_contacts', 'wall_contacts', 'min_clearance_m',
                'min_wall_clearance_m')
        parts.append(_table(('site', *keys),
                            [(_text(site), *(_text(values.get(k, '?')) for k in keys))
                             for site, values in contacts.items()]))
    else:
        parts.append('<p class="note">Contacts: not recorded (no <code>fleet_sim/contacts'
                     '</code> in the bags).</p>')
    clearance = summary.get('clearance')
    if clearance:
        columns = ('min_clearance_m', 'contacts')
        parts.append('<p>Clearance between the bodies, from the recorded states:</p>')
        parts.append(_table(('site', 'footprint', *columns),
                            [(_text(site), _text(values.get('footprint', '?')),
                              *(_number(values.get(k)) for k in columns))
                             for site, values in clearance.items()]))
    for site, rejected in summary.get('rejected_messages', {}).items():
        listed = rejected[:MAX_LISTED_REJECTIONS]
        more = len(rejected) - len(listed)
        parts.append(f'<h3>Rejected on {_text(site)}</h3><pre>'
                     + '\n'.join(_text(r) for r in listed)
                     + (f'\n... and {more} more (summary.json lists them all)' if more else '')
                     + '</pre>')
    return '<section id="problems">' + ''.join(parts) + '</section>'


def build_report(summary: Mapping[str, Any], figures: Mapping[str, bytes],
                 replay: Mapping[str, Any] | None) -> str:
    """Return the page.

    Args:
        summary: The run's summary.json content (``analyze``).
        figures: PNG bytes by figure name (``snapshots``, ``speeds``, ``delay``,
            ``delay_histogram``); a missing one is named with the reason from the summary's
            ``figures_not_made``.
        replay: The swarm over time (``replay_data``), or None when there is none.

    """
    not_made = summary.get('figures_not_made', {})
    title = f'swarmnet run {summary.get("run", "")}'
    delays = '<h2>Delays</h2>'
    if summary.get('delay'):
        delays += _figure('delay', figures, not_made) + _figure('delay_histogram', figures,
                                                                not_made)
    else:
        delays += '<p class="note">No link logs: no bridge in this run.</p>'
    body = ''.join((
        f'<h1>{_text(title)}</h1>',
        _summary_section(summary),
        '<section id="snapshots"><h2>Snapshots</h2>'
        + _figure('snapshots', figures, not_made) + '</section>',
        _replay_section(replay),
        '<section id="speeds"><h2>Speed convergence</h2>'
        + _figure('speeds', figures, not_made) + '</section>',
        f'<section id="delays">{delays}</section>',
        _commands_section(summary),
        _problems_section(summary)))
    return ('<!DOCTYPE html>\n<html lang="en"><head><meta charset="utf-8">'
            f'<title>{_text(title)}</title><style>{_STYLE}</style></head>'
            f'<body>{body}</body></html>\n')
