"""The offline track and calibrate commands on a recorded synthetic folder."""

from __future__ import annotations

import csv
import math

from arenas import make_arena
import cv2
import numpy as np
from overhead_tracker.calibration import load_calibrations
from overhead_tracker.offline import calibrate_main, CSV_COLUMNS, track_main
from overhead_tracker.synthetic import Effects, overhead_view
import pytest
from scenes import circle_fleet, record
import yaml


@pytest.fixture
def recorded(tmp_path):
    arena = make_arena(robots=5)
    arena_file = tmp_path / 'arena.yaml'
    arena_file.write_text(yaml.safe_dump({
        'arena': {'size_m': [2.0, 1.5]},
        'reference_tags': [{'id': t.tag_id, 'x': t.x, 'y': t.y, 'theta': t.theta,
                            'size_m': t.size_m} for t in arena.reference_tags.values()],
        'robot_defaults': {'tag_size_m': 0.04},
        'robots': [{'id': i} for i in range(5)]}), encoding='utf-8')
    view = overhead_view(1280, 720, arena.size_m, tilt_deg=8.0)
    fleet = circle_fleet(5)
    recording = record(arena, view, fleet.at, count=30, fps=30.0,
                       effects=Effects(noise_sigma=2.0))
    folder = tmp_path / 'frames'
    folder.mkdir()
    for k, frame in enumerate(recording.frames):
        cv2.imwrite(str(folder / f'{k:05d}.png'), frame)
    return arena_file, folder, fleet, view


def _read_poses(path):
    with path.open(encoding='utf-8') as file:
        rows = list(csv.reader(file))
    return rows[0], rows[1:]


def test_track_writes_one_row_per_robot_per_frame_from_t_zero(tmp_path, recorded, capsys):
    arena_file, folder, fleet, view = recorded
    out = tmp_path / 'poses.csv'
    status = track_main(['--video', str(folder), '--arena', str(arena_file), '--out', str(out),
                         '--fps', '30'])
    assert status == 0
    header, body = _read_poses(out)
    assert tuple(header) == CSV_COLUMNS
    # One row per robot seen per frame, its first frame included: as many as truth rows in view.
    seen = 0
    for k in range(30):
        pixels = view.project(fleet.at(k / 30).positions)
        seen += int(((pixels >= 0) & (pixels < (1280, 720))).all(axis=1).sum())
    assert seen == 30 * 5
    assert len(body) == seen
    first = [row for row in body if float(row[0]) == 0.0]
    assert sorted(int(row[1]) for row in first) == list(range(5))
    # Frame 0: pose known, velocity not yet (empty, not an invented zero).
    assert all(row[5] == '' and row[6] == '' for row in first)
    later = [row for row in body if float(row[0]) > 0.0]
    assert all(row[5] != '' and row[6] != '' for row in later)
    assert float(body[-1][0]) == pytest.approx(29 / 30, abs=1e-6)
    errors = []
    for row in body:
        t, robot_id, x, y = float(row[0]), int(row[1]), float(row[2]), float(row[3])
        truth = fleet.at(t)
        errors.append(math.hypot(x - truth.positions[robot_id, 0],
                                 y - truth.positions[robot_id, 1]))
    assert max(errors) < 1e-3
    assert 'reprojection error' in capsys.readouterr().err


def test_track_reports_the_same_rows_with_and_without_the_decode_thread(tmp_path, recorded):
    arena_file, folder, _, _ = recorded
    outputs = []
    for option in ('--decode-thread', '--no-decode-thread'):
        out = tmp_path / f'poses{option}.csv'
        assert track_main(['--video', str(folder), '--arena', str(arena_file), '--out',
                           str(out), option]) == 0
        outputs.append(out.read_text(encoding='utf-8'))
    assert outputs[0] == outputs[1]


def test_track_names_an_undecodable_file_and_goes_on(tmp_path, recorded, capsys):
    arena_file, folder, _, _ = recorded
    broken = folder / '00015.png'
    broken.write_bytes(b'not a png')
    out = tmp_path / 'poses.csv'
    assert track_main(['--video', str(folder), '--arena', str(arena_file), '--out',
                       str(out)]) == 0
    err = capsys.readouterr().err
    assert f'cannot read image {broken}' in err
    assert '29 frames' in err and '1 unreadable' in err
    _, body = _read_poses(out)
    assert len(body) == 29 * 5


def test_calibrate_writes_the_file_and_reports_millimetres(tmp_path, recorded, capsys):
    arena_file, folder, _, _ = recorded
    out = tmp_path / 'calibration.yaml'
    status = calibrate_main(['--source', str(folder), '--arena', str(arena_file), '--out',
                             str(out), '--frames', '5', '--camera', 'left'])
    printed = capsys.readouterr().out
    assert status == 0
    assert 'camera left: reprojection error' in printed and ' mm RMS' in printed
    calibration = load_calibrations(out)['left']
    assert calibration.reprojection_rms_mm < 0.5
    # The saved calibration drives track.
    poses = tmp_path / 'poses.csv'
    assert track_main(['--video', str(folder), '--arena', str(arena_file), '--out', str(poses),
                       '--calibration', str(out), '--camera', 'left']) == 0
    assert len(poses.read_text(encoding='utf-8').splitlines()) == 1 + 30 * 5


def test_calibrate_refuses_an_error_above_the_limit(tmp_path, recorded):
    arena_file, folder, _, _ = recorded
    out = tmp_path / 'calibration.yaml'
    assert calibrate_main(['--source', str(folder), '--arena', str(arena_file), '--out',
                           str(out), '--frames', '2', '--max-error-mm', '1e-6']) == 2
    assert not out.exists()


def test_commands_fail_with_a_message_on_bad_input(tmp_path, recorded, capsys):
    arena_file, folder, _, _ = recorded
    assert track_main(['--video', str(folder), '--arena', str(tmp_path / 'none.yaml'),
                       '--out', str(tmp_path / 'p.csv')]) == 1
    assert 'cannot read arena file' in capsys.readouterr().err
    assert track_main(['--video', str(tmp_path / 'none.mp4'), '--arena', str(arena_file),
                       '--out', str(tmp_path / 'p.csv')]) == 1
    assert 'no such video file' in capsys.readouterr().err
    empty = tmp_path / 'empty'
    empty.mkdir()
    cv2.imwrite(str(empty / 'blank.png'), np.full((720, 1280), 128, np.uint8))
    assert calibrate_main(['--source', str(empty), '--arena', str(arena_file), '--out',
                           str(tmp_path / 'c.yaml'), '--frames', '1']) == 1
    assert '0 reference tag(s) seen' in capsys.readouterr().err
    assert track_main(['--video', str(folder), '--arena', str(arena_file), '--out',
                       str(tmp_path / 'p.csv'), '--calibration', str(tmp_path / 'c.yaml')]) == 1
    assert 'cannot read calibration file' in capsys.readouterr().err
    assert calibrate_main(['--source', str(folder), '--arena', str(arena_file), '--out',
                           str(tmp_path / 'c.yaml'), '--frames', '2', '--intrinsics',
                           str(tmp_path / 'no_intrinsics.yaml')]) == 1
    assert 'cannot read intrinsics file' in capsys.readouterr().err
    assert calibrate_main(['--source', str(folder), '--arena', str(arena_file), '--out',
                           str(tmp_path / 'no_dir' / 'c.yaml'), '--frames', '2']) == 1
    assert 'cannot write calibration file' in capsys.readouterr().err
    assert track_main(['--video', str(folder), '--arena', str(arena_file), '--out',
                       str(tmp_path / 'no_dir' / 'p.csv')]) == 1
    assert 'cannot write' in capsys.readouterr().err
