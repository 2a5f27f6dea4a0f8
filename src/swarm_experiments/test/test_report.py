"""report.html: self-contained, every section, and loaded in headless Chromium without an error."""

from html.parser import HTMLParser
import io
import json
import pathlib
import re
import shutil
import subprocess

from bagtools import (header, link_stats, path_msg, state_matrix, T, TYPES, write_bag,
                      write_link)
import pytest
from swarm_experiments.analyze import analyze
from swarm_experiments.report import build_report, problems

S = 1_000_000_000
SECTIONS = ('summary', 'snapshots', 'replay', 'speeds', 'delays', 'commands', 'problems')


def contacts_msg(contacts, pairs):
    values = [T['diagnostic_msgs/msg/KeyValue'](key=key, value=value) for key, value in
              (('contacts', str(contacts)), ('pair_contacts', str(pairs)),
               ('wall_contacts', str(contacts - pairs)), ('min_clearance_m', '0.0123'),
               ('min_wall_clearance_m', '0.2000'))]
    status = T['diagnostic_msgs/msg/DiagnosticStatus'](
        level=1, name='fleet_sim: body contacts', message='', hardware_id='ucla',
        values=values)
    return T[TYPES['fleet_sim/contacts']](header=header(0), status=[status])


@pytest.fixture(scope='module')
def analyzed(tmp_path_factory):
    """Two sites over 5 s, analysed once: UCLA's leader moves, UC's robots too, 2 contacts."""
    run = tmp_path_factory.mktemp('report') / 'run'
    (run / 'links').mkdir(parents=True)

    def ucla(k):
        return state_matrix('ucla', k, k * S // 10, [0, 1, 2],
                            [[1 + k * 0.01, 1.0], [1.0, 1.5], [1.5, 1.5 + k * 0.005]],
                            [[0.1, 0.0], [0.0, 0.0], [0.0, 0.05]], leader_id=0)

    def uc(k):
        return state_matrix('uc', k, k * S // 10, [101, 102],
                            [[2.0, 2.0 - k * 0.01], [2.5, 2.0]], [[0.0, -0.1], [0.0, 0.0]])
    reconnecting = link_stats('ucla', 'uc', sent=50, received=45)
    reconnecting.connects = 3
    messages = [('states', k * S // 10, ucla(k)) for k in range(51)]
    messages += [('remote/states', k * S // 10 + S // 100, uc(k)) for k in range(2, 51)]
    messages += [('leader/path', 1, path_msg([(1.0, 1.0), (2.0, 1.0), (2.0, 2.0)])),
                 ('bridge/link_stats', 5 * S, reconnecting),
                 ('fleet_sim/contacts', 4 * S, contacts_msg(2, 1))]
    write_bag(run / 'bags' / 'ucla', 'ucla', sorted(messages, key=lambda m: m[1]))
    write_bag(run / 'bags' / 'uc', 'uc',
              [('states', k * S // 10, uc(k)) for k in range(51)]
              + [('bridge/link_stats', 5 * S, link_stats('uc', 'ucla', sent=50, received=50))])
    write_link(run / 'links' / 'link_ucla_from_uc.csv',
               [(s, s * S // 10, 0.010 + 0.001 * (s % 7)) for s in range(50) if s != 4])
    write_link(run / 'links' / 'link_uc_from_ucla.csv',
               [(s, s * S // 10, 0.004 + 0.0005 * (s % 5)) for s in range(50)])
    (run / 'run.json').write_text(json.dumps({
        'experiment': '2', 'started_utc': '2026-12-17T08:00:00+00:00',
        'processes': {'ucla': ['/x/lib/swarm_control/controller --ros-args -r __ns:=/ucla'],
                      'uc': ['ip netns exec swx-b /x/lib/swarm_bridge/bridge']}}))
    # A netem run's relay counts, saved by the runner, read back by analyze.
    (run / 'relay.json').write_text(json.dumps({'a_to_b': {'forwarded': 120, 'lost': 3}}))
    return run, analyze(run)


class Links(HTMLParser):
    """Every src and href attribute of a page, and the text of its script elements."""

    def __init__(self):
        super().__init__()
        self.targets = []
        self.ids = set()

    def handle_starttag(self, tag, attrs):
        for name, value in attrs:
            if name in ('src', 'href'):
                self.targets.append((tag, value))
            if name == 'id':
                self.ids.add(value)


def parse(page):
    parser = Links()
    parser.feed(page)
    return parser


def test_analyze_writes_a_self_contained_report_with_every_section(analyzed):
    run_dir, summary = analyzed
    page = (run_dir / 'report.html').read_text()
    parsed = parse(page)
    # Every image is embedded; nothing points off the page (no http(s), no file, no CDN).
    assert parsed.targets, 'the page embeds the figures'
    assert all(value.startswith('data:image/png;base64,') for tag, value in parsed.targets)
    assert {tag for tag, _ in parsed.targets} == {'img'}
    assert not re.search(r'(src|href)\s*=\s*["\']?\s*(https?:)?//', page)
    assert '<link' not in page and '@import' not in page and 'url(' not in page
    assert set(SECTIONS) <= parsed.ids
    assert {'replay-svg', 'replay-slider', 'replay-data'} <= parsed.ids
    assert summary['figures'] == ['figures/snapshots.png', 'figures/speeds.png',
                                  'figures/delay.png', 'figures/delay_histogram.png']
    assert page.count('<img ') == 4
    # The summary table, the command lines and what went wrong.
    assert 'mean distance to the leader' in page and 'uc-&gt;ucla' in page
    assert '/x/lib/swarm_control/controller --ros-args -r __ns:=/ucla' in page
    assert 'ip netns exec swx-b' in page
    assert 'uc-&gt;ucla: 1 matrices lost' in page
    assert 'uc-&gt;ucla: the link reconnected 2 times' in page
    assert 'ucla: 2 body contacts (1 between robots, 1 with walls)' in page
    assert summary['contacts']['ucla']['min_clearance_m'] == '0.0123'
    assert summary['relay'] == {'a_to_b': {'forwarded': 120, 'lost': 3}}
    assert 'relay direction' in page
    # The replay: every robot at every kept instant, the leader marked.
    replay = json.loads(re.search(r'id="replay-data">(.*?)</script>', page, re.S).group(1))
    assert replay['sites'] == ['ucla'] * 3 + ['uc'] * 2 and replay['leader'] == 0
    assert len(replay['positions']) == len(replay['times']) > 40
    assert replay['positions'][-1][0] == pytest.approx([1.5, 1.0])
    assert replay['colors'] == {'ucla': 'blue', 'uc': 'red'}


def test_a_page_names_what_is_missing_instead_of_inventing_it():
    summary = {'run': 'runs/x', 'delay': {}, 'final': {}, 'settled': {},
               'figures_not_made': {'snapshots': 'no frame holds the whole swarm'},
               'rejected_messages': {'ucla': [f'/ucla/states at {k}: duplicate ids [1]'
                                              for k in range(60)]}}
    page = build_report(summary, {}, None)
    assert set(SECTIONS) <= parse(page).ids
    assert 'Not made: no frame holds the whole swarm' in page
    assert 'Contacts: not recorded (no <code>fleet_sim/contacts</code> in the bags)' in page
    assert 'run.json holds no command lines' in page
    assert 'nothing to replay' in page and '<script' not in page
    assert '... and 10 more (summary.json lists them all)' in page
    assert problems(summary) == ['ucla: 60 messages rejected (failed validation)',
                                 'figure snapshots not made: no frame holds the whole swarm']


def test_a_failed_run_says_so_first():
    summary = {'run': 'runs/x', 'experiment': {'error': "sites ['uc'] not up after 30 s"}}
    assert problems(summary) == ["the run failed: sites ['uc'] not up after 30 s"]
    assert 'the run failed: sites [&#x27;uc&#x27;] not up after 30 s' in \
        build_report(summary, {}, None)


def test_a_script_closing_tag_in_the_data_cannot_end_the_script():
    replay = {'times': [0.0], 'sites': ['</script><b>'], 'ids': [1], 'leader': None,
              'colors': {}, 'positions': [[[0, 0]]], 'path': [], 'arena': [0, 0, 1, 1],
              'bounds': [0, 0, 1, 1]}
    page = build_report({'run': 'x'}, {}, replay)
    assert '</script><b>' not in page


CHROMIUM = shutil.which('chromium') or shutil.which('chromium-browser')
CONSOLE = re.compile(r':CONSOLE[:(]\d*\)?\]? ?(.*)')


def chromium(page: pathlib.Path, profile: pathlib.Path, *mode: str) -> subprocess.Popen:
    """Start headless Chromium on ``page``; its console messages go to stderr."""
    return subprocess.Popen(
        [CHROMIUM, '--headless=new', '--disable-gpu', '--no-sandbox', '--enable-logging=stderr',
         '--v=0', f'--user-data-dir={profile}', '--no-first-run', '--disable-extensions',
         '--disable-background-networking', '--disable-component-update', '--disable-sync',
         '--window-size=1100,2400', *mode, page.as_uri()],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def console_messages(stderr: str) -> list[str]:
    """Return the page's console messages in Chromium's log (the page itself logs nothing)."""
    return [match.group(1) for line in stderr.splitlines() if (match := CONSOLE.search(line))]


def test_console_messages_are_found_in_chromium_log_lines():
    line = ('[13171:13171:1217/081030.122312:INFO:CONSOLE:1] "Uncaught ReferenceError: '
            'boom is not defined", source: file:///tmp/report.html (1)')
    assert console_messages('noise\n' + line) == [
        '"Uncaught ReferenceError: boom is not defined", source: file:///tmp/report.html (1)']
    assert console_messages('[1:2:3:INFO:CONSOLE(12)] "x", source: y (12)') == \
        ['"x", source: y (12)']
    assert console_messages('[1:2:ERROR:dbus/bus.cc:405] Failed to connect to the bus') == []


@pytest.mark.skipif(CHROMIUM is None, reason='chromium is not installed (Debian: apt-get '
                    'install chromium; scripts/setup.sh does it as root)')
def test_report_loads_in_headless_chromium_without_console_error(analyzed, tmp_path):
    from PIL import Image

    page = analyzed[0] / 'report.html'
    broken = tmp_path / 'broken.html'
    broken.write_text(page.read_text().replace('const slider', 'notDefined(); const slider', 1))
    shot = tmp_path / 'report.png'
    # Both loads at once: each takes seconds, mostly Chromium starting.
    runs = {'page': chromium(page, tmp_path / 'p1', '--dump-dom', f'--screenshot={shot}'),
            'broken': chromium(broken, tmp_path / 'p2', '--dump-dom')}
    out = {}
    for name, process in runs.items():
        try:
            out[name] = process.communicate(timeout=60)
        finally:
            process.kill()
        assert process.returncode == 0, f'{name}: {out[name][1][-2000:]}'
    assert console_messages(out['page'][1]) == []
    # A page whose script fails is caught by the same check.
    (error,) = console_messages(out['broken'][1])
    assert 'Uncaught ReferenceError: notDefined is not defined' in error
    # The script ran: the time label is set and every robot is drawn.
    dom = out['page'][0]
    assert re.search(r'<span id="replay-time">\d+\.\d s</span>', dom)
    assert dom.count('<circle') == 4 and 'M' in dom.split('<path', 1)[1]
    # The screenshot shows the page and its figures: many colours, not a blank page.
    image = Image.open(io.BytesIO(shot.read_bytes())).convert('RGB')
    assert image.size == (1100, 2400)
    colours = image.getcolors(maxcolors=1 << 20)
    assert colours is not None and len(colours) > 200
