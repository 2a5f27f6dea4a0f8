"""Lens calibration from rendered ChArUco boards seen through a known distorted camera."""

from __future__ import annotations

import math

from arenas import make_arena
import cv2
import numpy as np
from overhead_tracker.calibration import (CalibrationStore, load_calibrations, load_intrinsics,
                                          save_intrinsics)
from overhead_tracker.detection import TagDetector
from overhead_tracker.errors import CalibrationError
from overhead_tracker.intrinsics import BoardSpec, IntrinsicsAccumulator
from overhead_tracker.offline import calibrate_intrinsics_main
from overhead_tracker.pipeline import CameraFrame, PipelineSettings, TrackingPipeline
from overhead_tracker.synthetic import overhead_view
import pytest
from scenes import circle_fleet, record
import yaml

SIZE = (800, 600)
K = np.array([[700.0, 0.0, 405.0], [0.0, 702.0, 296.0], [0.0, 0.0, 1.0]])
DIST = np.array([-0.25, 0.08, 0.001, -0.0005, 0.0])
SPEC = BoardSpec(squares=(9, 6), square_m=0.03, marker_m=0.022, dictionary='4x4_50')
TEXELS_PER_M = 100 / 0.03  # 100 texels a square


def _rotation(ax_deg, ay_deg):
    rvec = np.array([math.radians(ax_deg), math.radians(ay_deg), 0.0])
    return cv2.Rodrigues(rvec)[0]


def render_views():
    """Board views at several poses and image places, through K and DIST (exact warp)."""
    board = SPEC.board()
    columns, rows = SPEC.squares
    texture = board.generateImage((int(columns * 100), int(rows * 100)), marginSize=0)
    texture = cv2.copyMakeBorder(texture, 100, 100, 100, 100, cv2.BORDER_CONSTANT, value=255)
    # Pre-filtered (about 2.6 texels an image pixel): point sampling would alias the edges.
    texture = cv2.GaussianBlur(texture.astype(np.float32), (0, 0), 1.5)
    # Distorted pixel -> normalised ideal ray, once for every pixel.
    u, v = np.meshgrid(np.arange(SIZE[0], dtype=np.float64), np.arange(SIZE[1], dtype=np.float64))
    pixels = np.stack((u.ravel(), v.ravel()), axis=-1).reshape(-1, 1, 2)
    rays = cv2.undistortPoints(pixels, K, DIST).reshape(-1, 2)
    rays_h = np.column_stack((rays, np.ones(len(rays))))
    width, height = columns * SPEC.square_m, rows * SPEC.square_m
    views = []
    for ax, ay, dx, dy in [(0, 0, 0.0, 0.0), (25, 0, -0.14, -0.10), (-25, 0, 0.14, 0.10),
                           (0, 25, 0.14, -0.10), (0, -25, -0.14, 0.10), (20, 20, 0.15, 0.11),
                           (-20, -20, -0.15, -0.11), (15, -20, 0.0, 0.12),
                           (-15, 20, 0.0, -0.12), (10, 10, 0.22, 0.16), (-10, 10, -0.22, 0.16),
                           (10, -10, 0.22, -0.16), (-10, -10, -0.22, -0.16)]:
        rotation = _rotation(ax, ay)
        # Board centre at (dx, dy, 0.55) in the camera frame.
        translation = np.array([dx, dy, 0.55]) - rotation @ np.array([width / 2, height / 2, 0])
        plane = np.column_stack((rotation[:, 0], rotation[:, 1], translation))
        board_points = rays_h @ np.linalg.inv(plane).T
        board_points = board_points[:, :2] / board_points[:, 2:3]
        texel = board_points * TEXELS_PER_M - 0.5 + 100
        map_x = texel[:, 0].reshape(SIZE[1], SIZE[0]).astype(np.float32)
        map_y = texel[:, 1].reshape(SIZE[1], SIZE[0]).astype(np.float32)
        image = cv2.remap(texture, map_x, map_y, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT,
                          borderValue=128)
        views.append(np.clip(cv2.GaussianBlur(image, (0, 0), 0.7) + 0.5, 0, 255)
                     .astype(np.uint8))
    return views


@pytest.fixture(scope='module')
def views():
    return render_views()


def undistortion_error_px(matrix, dist):
    """Largest residual over the image between the true and the estimated undistortion.

    Up to a homography: the floor homography absorbs any pinhole difference (focal length,
    centre), so what is left is the lens error the tracker sees.
    """
    u, v = np.meshgrid(np.linspace(0, SIZE[0] - 1, 33), np.linspace(0, SIZE[1] - 1, 25))
    pixels = np.stack((u.ravel(), v.ravel()), axis=-1).reshape(-1, 1, 2)
    true = cv2.undistortPoints(pixels, K, DIST, P=K).reshape(-1, 2)
    estimated = cv2.undistortPoints(pixels, matrix, dist, P=matrix).reshape(-1, 2)
    homography, _ = cv2.findHomography(estimated, true, 0)
    mapped = cv2.perspectiveTransform(estimated.reshape(-1, 1, 2), homography).reshape(-1, 2)
    return float(np.linalg.norm(true - mapped, axis=1).max())


def test_rendered_boards_give_the_true_lens(views):
    accumulator = IntrinsicsAccumulator(SPEC)
    for image in views:
        assert accumulator.add(image) >= 20
    intrinsics = accumulator.calibrate()
    print(f'rms {intrinsics.rms_px:.3f} px, K {intrinsics.camera_matrix.round(2).tolist()}, '
          f'dist {intrinsics.dist_coeffs.round(4).tolist()}, undistortion error '
          f'{undistortion_error_px(intrinsics.camera_matrix, intrinsics.dist_coeffs):.3f} px')
    assert intrinsics.rms_px < 0.15
    np.testing.assert_allclose(intrinsics.camera_matrix, K, rtol=0, atol=1.5)
    # Uncorrected, the image corners are tens of pixels off; corrected, a fraction of a pixel.
    assert undistortion_error_px(K, np.zeros(5)) > 20.0
    assert undistortion_error_px(intrinsics.camera_matrix, intrinsics.dist_coeffs) < 0.5


def test_too_few_views_are_refused(views):
    accumulator = IntrinsicsAccumulator(SPEC)
    accumulator.add(views[0])
    accumulator.add(np.full((SIZE[1], SIZE[0]), 128, np.uint8))
    with pytest.raises(CalibrationError, match='seen .* in 1 of 2 frame'):
        accumulator.calibrate()


def test_command_writes_the_intrinsics_into_the_calibration_file(tmp_path, views, capsys):
    folder = tmp_path / 'board'
    folder.mkdir()
    for k, image in enumerate(views):
        cv2.imwrite(str(folder / f'{k:03d}.png'), image)
    out = tmp_path / 'calibration.yaml'
    # An existing homography of that camera (made without intrinsics) and another camera.
    entry = {'image_size': list(SIZE), 'image_to_arena': np.diag([1e-3, 1e-3, 1.0]).tolist()}
    out.write_text(yaml.safe_dump({'cameras': {'top': entry, 'left': entry}}), encoding='utf-8')
    status = calibrate_intrinsics_main(['--source', str(folder), '--out', str(out),
                                        '--camera', 'top', '--squares', '9x6'])
    printed = capsys.readouterr().out
    assert status == 0, printed
    assert 'camera top: reprojection error' in printed and ' px RMS over 13 board views' in printed
    matrix, dist = load_intrinsics(out, 'top')
    assert undistortion_error_px(matrix, dist) < 0.5
    assert 'homography of camera top was made without these intrinsics' in printed
    # Intrinsics only for top (calibrate adds the homography); left untouched.
    assert sorted(load_calibrations(out)) == ['left']
    assert load_intrinsics(out, 'left') is None
    assert calibrate_intrinsics_main(['--source', str(tmp_path), '--out', str(out)]) == 1
    assert 'no images' in capsys.readouterr().err
    empty = tmp_path / 'empty'
    empty.mkdir()
    cv2.imwrite(str(empty / 'grey.png'), np.full((SIZE[1], SIZE[0]), 128, np.uint8))
    assert calibrate_intrinsics_main(['--source', str(empty), '--out', str(out)]) == 1
    assert 'ChArUco board seen' in capsys.readouterr().err
    with pytest.raises(SystemExit) as usage:
        calibrate_intrinsics_main(['--source', str(folder), '--out', str(out),
                                   '--squares', 'nine'])
    assert usage.value.code == 2


def test_the_tracker_calibrates_with_the_intrinsics_of_its_calibration_file(tmp_path):
    arena = make_arena(robots=2)
    view = overhead_view(1280, 720, arena.size_m, tilt_deg=10.0)
    path = tmp_path / 'calibration.yaml'
    save_intrinsics(path, 'top', view.camera_matrix, np.zeros(5), 0.1, (1280, 720))
    store = CalibrationStore(path)
    assert store.load() == {}
    lenses = store.intrinsics()
    pipeline = TrackingPipeline(arena, ['top'], TagDetector(),
                                settings=PipelineSettings(calibration_frames=2),
                                intrinsics=lenses)
    recording = record(arena, view, circle_fleet(2).at, count=2, fps=30.0)
    for frame, stamp in zip(recording.frames, recording.stamps_ns):
        pipeline.process([CameraFrame('top', frame, stamp)])
    calibration = pipeline.calibration('top')
    assert calibration is not None
    np.testing.assert_array_equal(calibration.camera_matrix, view.camera_matrix)
    # Saved with its homography, the intrinsics and their error stay in the file.
    store.save([calibration])
    assert load_calibrations(path)['top'].camera_matrix is not None
    assert yaml.safe_load(path.read_text(encoding='utf-8'))['cameras']['top'][
        'intrinsics_rms_px'] == 0.1
