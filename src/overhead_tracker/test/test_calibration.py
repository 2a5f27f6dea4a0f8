"""Arena homography from reference tags, and the calibration file."""

from __future__ import annotations

import cv2
import numpy as np
from overhead_tracker.calibration import (apply_homography, CalibrationStore,
                                          estimate_calibration, load_calibrations,
                                          ReferenceAccumulator, save_calibrations)
from overhead_tracker.detection import TagDetector
from overhead_tracker.errors import ArenaError, CalibrationError
from overhead_tracker.synthetic import Effects, overhead_view, reference_poses, SceneRenderer
import pytest


def true_reference_corners(arena, view):
    return {tag.tag_id: view.project(tag.corners()) for tag in arena.reference_tags.values()}


def test_exact_corners_give_the_true_homography(arena):
    view = overhead_view(1280, 720, arena.size_m, tilt_deg=15.0)
    calibration = estimate_calibration('top', (1280, 720), true_reference_corners(arena, view),
                                       arena)
    assert calibration.reprojection_rms_mm < 1e-3
    points = np.array([[0.3, 0.2], [1.7, 1.3], [1.0, 0.75]])
    np.testing.assert_allclose(calibration.to_arena(view.project(points)), points, atol=1e-6)
    np.testing.assert_allclose(calibration.to_image(points), view.project(points), atol=1e-3)


@pytest.mark.parametrize('tilt_deg', [0.0, 15.0])
def test_calibration_from_rendered_frames_is_submillimetre(arena, tilt_deg):
    view = overhead_view(1280, 720, arena.size_m, tilt_deg=tilt_deg)
    renderer = SceneRenderer(view)
    detector = TagDetector()
    accumulator = ReferenceAccumulator(arena)
    rng = np.random.default_rng(4)
    for _ in range(5):
        frame = renderer.render(reference_poses(arena), Effects(noise_sigma=3.0), rng)
        accumulator.add(detector.detect(frame))
    calibration = estimate_calibration('top', (1280, 720), accumulator.mean_corners(), arena)
    print(f'tilt {tilt_deg}: reprojection {calibration.reprojection_rms_mm:.3f} mm RMS')
    assert calibration.reprojection_rms_mm < 0.3
    assert calibration.reference_ids == (500, 501, 502, 503)
    # Mapping error over the whole floor, against the true view.
    grid = np.array([(x, y) for x in np.linspace(0.1, 1.9, 7) for y in np.linspace(0.1, 1.4, 5)])
    error = np.linalg.norm(calibration.to_arena(view.project(grid)) - grid, axis=1)
    assert error.max() < 0.5e-3


def test_too_few_or_collinear_reference_tags_are_refused(arena):
    view = overhead_view(1280, 720, arena.size_m)
    corners = true_reference_corners(arena, view)
    with pytest.raises(CalibrationError, match=r'1 reference tag\(s\) seen \[500\], need 2'):
        estimate_calibration('top', (1280, 720), {500: corners[500]}, arena)
    with pytest.raises(CalibrationError, match='0 reference tag'):
        estimate_calibration('top', (1280, 720), {}, arena)
    # Reference tags of a micrometre on a line: no plane can be fitted to that.
    from overhead_tracker.arena import parse_arena
    line = parse_arena({'arena': {'size_m': [2.0, 1.5]}, 'reference_tags': [
        {'id': 1, 'x': 0.1, 'y': 0.1, 'size_m': 1e-6},
        {'id': 2, 'x': 1.9, 'y': 0.1, 'size_m': 1e-6}]})
    pixels = {tag.tag_id: view.project(tag.corners()) for tag in line.reference_tags.values()}
    with pytest.raises(CalibrationError, match='collinear'):
        estimate_calibration('top', (1280, 720), pixels, line)


def test_intrinsics_undistort_the_corners_first(arena):
    view = overhead_view(1280, 720, arena.size_m)
    matrix = view.camera_matrix
    distortion = np.array([-0.2, 0.05, 0.0, 0.0, 0.0])
    distorted = {}
    rotation = view.rotation
    translation = -rotation @ view.eye
    rvec, _ = cv2.Rodrigues(rotation)
    for tag in arena.reference_tags.values():
        floor = np.column_stack((tag.corners(), np.zeros(4)))
        pixels, _ = cv2.projectPoints(floor, rvec, translation, matrix, distortion)
        distorted[tag.tag_id] = pixels.reshape(4, 2)
    plain = estimate_calibration('top', (1280, 720), distorted, arena)
    corrected = estimate_calibration('top', (1280, 720), distorted, arena,
                                     camera_matrix=matrix, dist_coeffs=distortion)
    assert corrected.reprojection_rms_mm < 1e-3 < plain.reprojection_rms_mm


def test_calibration_file_round_trip_keeps_other_cameras(tmp_path, arena):
    view = overhead_view(1280, 720, arena.size_m)
    left = estimate_calibration('left', (1280, 720), true_reference_corners(arena, view), arena)
    right = estimate_calibration('right', (1280, 720), true_reference_corners(arena, view),
                                 arena, camera_matrix=view.camera_matrix,
                                 dist_coeffs=np.zeros(5))
    path = tmp_path / 'calibration.yaml'
    save_calibrations(path, [left])
    save_calibrations(path, [right])
    loaded = load_calibrations(path)
    assert sorted(loaded) == ['left', 'right']
    np.testing.assert_allclose(loaded['left'].image_to_arena, left.image_to_arena)
    assert loaded['right'].camera_matrix is not None
    assert loaded['left'].image_size == (1280, 720)
    point = np.array([[640.0, 360.0]])
    np.testing.assert_allclose(apply_homography(loaded['left'].image_to_arena, point),
                               left.to_arena(point))


@pytest.mark.parametrize('text, match', [
    ('cameras: {}', 'no "cameras" mapping'),
    ('cameras: {top: {image_size: [1, 2], image_to_arena: [[1, 0], [0, 1]]}}', 'shape'),
    ('cameras: {top: {image_size: [1, 2], image_to_arena: [[0, 0, 0], [0, 0, 0], [0, 0, 0]]}}',
     'singular'),
    ('cameras: {top: {image_size: [1], image_to_arena: [[1, 0, 0], [0, 1, 0], [0, 0, 1]]}}',
     'image_size'),
    ('cameras: [unclosed', 'not valid YAML'),
])
def test_malformed_calibration_files_are_rejected(tmp_path, text, match):
    path = tmp_path / 'calibration.yaml'
    path.write_text(text, encoding='utf-8')
    with pytest.raises(ArenaError, match=match):
        load_calibrations(path)


def test_missing_calibration_file_is_named(tmp_path):
    with pytest.raises(ArenaError, match='cannot read calibration file .*absent.yaml'):
        load_calibrations(tmp_path / 'absent.yaml')


def test_the_calibration_store_reads_an_existing_file_and_writes_after_calibrations(tmp_path,
                                                                                    arena):
    view = overhead_view(1280, 720, arena.size_m)
    calibration = estimate_calibration('top', (1280, 720), true_reference_corners(arena, view),
                                       arena)
    none = CalibrationStore('')
    assert none.path is None and not none.exists and none.load() == {}
    none.save([calibration])                                # no file: nothing written
    assert list(tmp_path.iterdir()) == []
    store = CalibrationStore(tmp_path / 'calibration.yaml')
    assert not store.exists and store.load() == {}          # not written yet
    store.save([calibration])
    assert store.exists and sorted(store.load()) == ['top']
    np.testing.assert_allclose(store.load()['top'].image_to_arena, calibration.image_to_arena)


def test_an_unwritable_calibration_file_is_named(tmp_path, arena):
    view = overhead_view(1280, 720, arena.size_m)
    calibration = estimate_calibration('top', (1280, 720), true_reference_corners(arena, view),
                                       arena)
    store = CalibrationStore(tmp_path / 'no_such_dir' / 'calibration.yaml')
    with pytest.raises(ArenaError, match='cannot write calibration file .*calibration.yaml'):
        store.save([calibration])
