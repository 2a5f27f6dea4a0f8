"""Sweep points from fabricated run results: failures kept and named, ratio, contacts, figure."""

import json

import pytest
from swarm_experiments.experiment import main as experiment_main
from swarm_experiments.figures import plot_sweep
from swarm_experiments.progress import format_duration, progress_bar, run_clock, run_progress
from swarm_experiments.sweep import (contacts, point_name, speed_ratio, sweep_document,
                                     sweep_point, sweep_series)


def summary(distance, spread, speed_mean=0.18, leader_speed=0.2, per_site_contacts=None):
    """Return a run's summary as analyze writes it, the parts a sweep reads."""
    result = {'settled': {'leader_distance_mean': distance, 'speed_std': spread,
                          'speed_mean': speed_mean, 'leader_speed': leader_speed,
                          'closest_pair': 0.3},
              'delay': {'uc->ucla': {'mean_s': 0.25, 'received': 100}}}
    if per_site_contacts is not None:
        result['contacts'] = per_site_contacts
    return result


def fabricated_sweep():
    """0-600 ms x 0-10 %: 500 ms never links (both losses), 600 ms at 10 % gives no metrics."""
    points = []
    for loss in (0.0, 5.0, 10.0):
        for delay in (0.0, 250.0, 500.0, 600.0):
            jitter = delay / 10
            if delay == 500.0:
                points.append(sweep_point(delay, loss, jitter, error="sites ['ucla'] not up "
                                          'after 30 s'))
            elif delay == 600.0 and loss == 10.0:
                points.append(sweep_point(delay, loss, jitter, summary(None, None)))
            else:
                site = {'contacts': str(int(delay // 100)), 'pair_contacts': '1',
                        'wall_contacts': '0', 'min_clearance_m': '0.0500'}
                points.append(sweep_point(delay, loss, jitter, summary(
                    0.8 + delay / 1000, 0.01 + loss / 500, leader_speed=0.2,
                    speed_mean=0.2 - delay / 5000,
                    per_site_contacts={'ucla': site, 'uc': dict(site, min_clearance_m='inf')})))
    return points


def test_a_failed_point_is_kept_and_named_with_its_reason():
    points = fabricated_sweep()
    assert len(points) == 12
    document = sweep_document(points, 40.0, [0, 250, 500, 600], [0, 5, 10])
    assert document['failed'] == {
        'delay500ms_loss0pct': "sites ['ucla'] not up after 30 s",
        'delay500ms_loss5pct': "sites ['ucla'] not up after 30 s",
        'delay500ms_loss10pct': "sites ['ucla'] not up after 30 s",
        'delay600ms_loss10pct': 'the run gave no settled leader_distance_mean, speed_std '
                                '(did the sites link?)'}
    assert [p['run'] for p in document['points']] == [p['run'] for p in points]
    json.dumps(document)  # JSON-ready
    failed = points[2]
    assert (failed['status'], failed['settled'], failed['speed_ratio'], failed['contacts']) \
        == ('failed', {}, None, None)
    good = points[1]
    assert good['status'] == 'ok' and 'reason' not in good
    assert good['speed_ratio'] == pytest.approx(0.15 / 0.2)
    assert good['contacts'] == {'contacts': 4, 'pair_contacts': 2, 'wall_contacts': 0,
                                'min_clearance_m': 0.05}
    assert good['jitter_ms'] == 25.0 and good['delay']['uc->ucla']['received'] == 100


def test_speed_ratio_and_contacts_are_none_when_undefined():
    assert speed_ratio({'speed_mean': 0.1, 'leader_speed': 0.001}) is None
    assert speed_ratio({'speed_mean': None, 'leader_speed': 0.2}) is None
    assert speed_ratio({'speed_mean': 0.19, 'leader_speed': 0.2}) == pytest.approx(0.95)
    assert contacts({'settled': {}}) is None  # not recorded: no number invented
    assert sweep_point(0, 0, 0, summary(0.8, 0.01))['contacts'] is None
    assert point_name(250.0, 5.0) == 'delay250ms_loss5pct'


def test_series_mark_failed_points_instead_of_dropping_them():
    series = sweep_series(fabricated_sweep(), 'speed_ratio')
    assert sorted(series) == [0.0, 5.0, 10.0]
    delays, values, failed = series[10.0]
    assert delays == [0.0, 250.0] and failed == [500.0, 600.0]
    assert values == pytest.approx([1.0, 0.75])
    assert sweep_series(fabricated_sweep(), 'contacts')[0.0][1] == [0.0, 4.0, 12.0]


def test_sweep_figure_draws_failed_points(tmp_path):
    path = plot_sweep(fabricated_sweep(), tmp_path / 'sweep.png')
    assert path.read_bytes()[:8] == b'\x89PNG\r\n\x1a\n'


def test_the_long_path_grid_is_the_default_sweep(monkeypatch, tmp_path):
    from swarm_experiments import netem
    calls = []
    monkeypatch.setattr(netem, 'run_sweep',
                        lambda out, duration, base, delays, losses, progress: calls.append(
                            (duration, delays, losses)) or [])
    assert experiment_main(['sweep', '--out', str(tmp_path / 's'), '--no-progress']) == 0
    assert calls == [(30.0, [0.0, 100.0, 250.0, 400.0, 500.0, 600.0], [0.0, 5.0, 10.0])]


def test_progress_bar_and_time_left():
    assert format_duration(42.4) == '42 s'
    assert format_duration(185) == '3 min 05 s'
    assert format_duration(3720) == '1 h 02 min'
    with pytest.raises(ValueError, match='not a duration'):
        format_duration(-1)
    assert progress_bar(0.0, 10) == '[----------]'
    assert progress_bar(0.5, 10) == '[#####-----]'
    assert progress_bar(1.7, 10) == '[##########]'
    # Point 3 of 18 under way for 20 s, 60 s a point: 40 s + 15 points x 60 s left.
    line = run_progress(2, 18, 20.0, 60.0)
    assert line == '3/18 points [###-----------------]  13 % | about 15 min 40 s left'
    # A point running longer than its estimate holds at its share, never negative time.
    assert run_progress(17, 18, 90.0, 60.0).endswith('100 % | about 0 s left')
    assert run_progress(18, 18, 0.0, 60.0) == '18/18 points [####################] 100 % | done'
    with pytest.raises(ValueError, match='bad progress'):
        run_progress(3, 2, 0.0, 60.0)
    # One run's clock: the bar and time left, or (behind a sweep's bar) the clock alone.
    assert run_clock(12.34, 60.0) == '[ 12.3/60 s] [##--------] 48 s left'
    assert run_clock(61.0, 60.0) == '[ 61.0/60 s] [##########] 0 s left'
    assert run_clock(12.34, 60.0, bar=False) == '[ 12.3/60 s]'


def test_run_sweep_keeps_a_failed_point_and_shows_its_bar(monkeypatch, tmp_path):
    import io

    from swarm_experiments import netem
    from swarm_experiments.errors import ExperimentError

    def fake_netem(out, duration, base, delay, jitter, loss, *, progress, stream,
                   progress_prefix):
        stream.write(progress_prefix() + ' | [  1.0/40 s]\n')
        if delay == 500.0:
            raise ExperimentError("sites ['ucla'] not up after 30 s")
        return summary(0.8, 0.01)
    drawn = []
    monkeypatch.setattr(netem, 'run_netem', fake_netem)
    monkeypatch.setattr(netem, 'plot_sweep', lambda points, path: drawn.append(len(points)))
    stream = io.StringIO()
    points = netem.run_sweep(tmp_path, 40.0, 50, [0.0, 500.0], [5.0], stream=stream)
    assert [p['status'] for p in points] == ['ok', 'failed']
    document = json.loads((tmp_path / 'sweep.json').read_text())
    assert document['failed'] == {'delay500ms_loss5pct': "sites ['ucla'] not up after 30 s"}
    assert document['delays_ms'] == [0.0, 500.0] and len(document['points']) == 2
    assert drawn == [1, 2]  # the figure is redrawn after every point
    lines = stream.getvalue().splitlines()
    assert lines[0].startswith('sweep: delay0ms_loss5pct | sweep 1/2 points [')
    assert lines[0].endswith('left') and 'about 2 min 10 s left' in lines[0]
    assert lines[1].startswith('sweep 1/2 points [')
    assert "sweep: delay500ms_loss5pct failed: sites ['ucla'] not up after 30 s" in lines
    assert lines[-1] == 'sweep: 2/2 points [####################] 100 % | done, 1 failed'
