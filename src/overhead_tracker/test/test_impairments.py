"""What real cameras do (issue 14): each impairment of the synthetic camera, detection under it.

Each test renders one or two 1280x720 frames of 20 small tags (40 mm, about 3 px a cell, as in
the benchmark) with one impairment and checks a modest bound that fails when the impairment
breaks detection; the measured figures are the benchmark's (bench/bench_tracker_pipeline.py).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
from overhead_tracker.calibration import CameraCalibration
from overhead_tracker.detection import Detections, TagDetector
from overhead_tracker.errors import TrackerError
from overhead_tracker.fusion import fuse
from overhead_tracker.measurement import RobotMeasurement
from overhead_tracker.synthetic import (Cable, Effects, Glare, Occluder, overhead_view,
                                        SceneRenderer, TagPose)
import pytest
from scenes import scattered_tags

VIEW = overhead_view(1280, 720, (2.0, 1.5), tilt_deg=8.0)
BASE = Effects(blur_sigma_px=0.8, noise_sigma=3.0, light_gradient=0.3, vignetting=0.3)


def matched(detections: Detections, truth: np.ndarray) -> tuple[int, np.ndarray]:
    """Tags found and their corner errors, px; no duplicate and no invented id."""
    ids = detections.ids.tolist()
    assert len(set(ids)) == len(ids), 'duplicate detections'
    assert set(ids) <= set(range(truth.shape[0])), f'invented tag ids in {ids}'
    if not ids:
        return 0, np.zeros(0)
    errors = np.concatenate([np.linalg.norm(c - truth[i], axis=1)
                             for i, c in zip(ids, detections.corners)])
    return len(ids), errors


def detect_frame(effects: Effects, tags: list[TagPose], seed: int = 5):
    renderer = SceneRenderer(VIEW)
    image = renderer.render(tags, effects, np.random.default_rng(seed))
    return image, renderer.true_corners(tags, effects.dist_coeffs)


@pytest.mark.parametrize('name, effects, least_found, median_px', [
    # Full frame alone (the bench's 100 % adds the guided search of the tracks); 6 before.
    ('noise 5, blur 1.3', dataclasses.replace(BASE, noise_sigma=5.0, blur_sigma_px=1.3), 14,
     0.35),
    ('low light', dataclasses.replace(BASE, gain=0.35, dark_offset=8.0, shot_noise=0.5), 18,
     0.3),
    ('JPEG 50', dataclasses.replace(BASE, jpeg_quality=50), 19, 0.3),
    ('lens distortion', dataclasses.replace(BASE, dist_coeffs=(-0.15, 0.03)), 19, 0.3),
])
def test_full_frame_detection_holds_up(name, effects, least_found, median_px):
    tags = scattered_tags(seed=21)
    image, truth = detect_frame(effects, tags)
    found, errors = matched(TagDetector().detect(image), truth)
    print(f'{name}: {found}/20 found, corner median {np.median(errors):.3f} px')
    assert found >= least_found
    assert np.median(errors) < median_px


def test_motion_blurred_tags_are_found_as_blobs_at_their_mid_exposure_pose():
    # 0.3 m/s over 30 ms: 9 mm, about 5.5 px (two cells) of motion blur on every tag.
    tags = scattered_tags(seed=21, speed=0.3)
    effects = dataclasses.replace(BASE, exposure_s=0.03)
    image, truth = detect_frame(effects, tags)
    detector = TagDetector()
    first = detector.detect(image)
    side = float(np.median(np.linalg.norm(truth - np.roll(truth, -1, axis=1), axis=2)))
    more = detector.detect_blobs(image, side, set(range(20)) - set(first.ids.tolist()), first)
    both = Detections(ids=np.concatenate((first.ids, more.ids)),
                      corners=np.concatenate((first.corners, more.corners)))
    found, errors = matched(both, truth)
    centres = [np.linalg.norm(c.mean(axis=0) - truth[i].mean(axis=0))
               for i, c in zip(both.ids, both.corners)]
    print(f'motion blur: {first.count} found by aruco, {found}/20 with blobs, centre RMS '
          f'{math.sqrt(np.mean(np.square(centres))):.3f} px')
    assert first.count <= 5 and found >= 12
    assert math.sqrt(np.mean(np.square(centres))) < 0.6


def test_rolling_shutter_shows_a_moving_tag_where_it_was_when_its_rows_were_read():
    readout = 0.03
    tag = TagPose(1, 1.0, 0.2, 0.3, 0.04, vx=0.3)   # near the bottom: read late
    renderer = SceneRenderer(VIEW)
    image = renderer.render([tag], dataclasses.replace(BASE, noise_sigma=0.0,
                                                       readout_s=readout))
    detected = TagDetector().detect(image)
    assert detected.ids.tolist() == [1]
    row = float(detected.corners[0, :, 1].mean())
    delay = (row / (VIEW.height - 1) - 0.5) * readout
    expected = renderer.true_corners([tag.at(delay)])[0].mean(axis=0)
    at_frame_time = renderer.true_corners([tag])[0].mean(axis=0)
    assert np.linalg.norm(at_frame_time - expected) > 1.0   # a real shift of a pixel or more
    assert np.linalg.norm(detected.corners[0].mean(axis=0) - expected) < 0.2


def test_a_measurement_at_its_own_time_is_moved_to_the_step_time():
    # A tag of a rolling-shutter frame is measured at its row's time; fusion moves it.
    measurement = RobotMeasurement(robot_id=3, t=0.99, position=np.array([1.0, 0.5]),
                                   position_cov=np.eye(2) * 1e-8, theta=0.0, theta_var=1e-4,
                                   cameras=('top',))
    fused = fuse([measurement], 1.0, lambda _: (np.array([0.3, 0.0]), np.eye(2) * 1e-6))
    assert fused[0].t == 1.0
    assert fused[0].position == pytest.approx([1.003, 0.5])


@pytest.mark.parametrize('name', ['cable', 'hand', 'glare'])
def test_occluded_or_glared_tags_are_missed_or_right_and_the_others_found(name):
    tags = scattered_tags(seed=21)
    renderer = SceneRenderer(VIEW)
    truth = renderer.true_corners(tags)
    centres = truth.mean(axis=1)
    side = float(np.linalg.norm(truth[0, 0] - truth[0, 1]))
    hit = [0, 1, 2]
    if name == 'cable':
        # One polyline through the centres of tags 0, 1 and 2.
        effects = dataclasses.replace(BASE, cables=(Cable(tuple(
            (float(u), float(v)) for u, v in centres[hit]), width_px=5.0),))
    elif name == 'hand':
        effects = dataclasses.replace(BASE, occluders=tuple(
            Occluder(float(u + 0.6 * side), float(v), 0.8 * side) for u, v in centres[hit]))
    else:
        effects = dataclasses.replace(BASE, glares=tuple(
            Glare(float(u + 0.2 * side), float(v), 0.12 * side) for u, v in centres[hit]))
    image = renderer.render(tags, effects, np.random.default_rng(4))
    detections = TagDetector().detect(image)
    found, _ = matched(detections, truth)
    for tag_id, corners in zip(detections.ids.tolist(), detections.corners):
        error = np.linalg.norm(corners - truth[tag_id], axis=1).max()
        # (The edge fit leaves a corner of a few clear tags 1-2 px off already.)
        assert error < 2.0, f'{name}: tag {tag_id} off by {error}'
    missed = set(range(3, 20)) - set(detections.ids.tolist())
    assert not missed, f'{name}: tags away from it missed: {missed}'
    print(f'{name}: {found}/20 found')


def test_guided_search_finds_a_faint_tag_the_full_frame_detection_misses():
    tags = scattered_tags(count=6, seed=8)
    renderer = SceneRenderer(VIEW)
    image = renderer.render(tags, dataclasses.replace(BASE, noise_sigma=0.0)).astype(np.float64)
    truth = renderer.true_corners(tags)
    # Tag 3 under a shadow: an eighth of the contrast (about 25 grey levels black to white).
    u0, v0 = np.floor(truth[3].min(axis=0)).astype(int) - 6
    u1, v1 = np.ceil(truth[3].max(axis=0)).astype(int) + 7
    region = image[v0:v1, u0:u1]
    image[v0:v1, u0:u1] = 120.0 + (region - 120.0) / 8.0
    noisy = image + np.random.default_rng(2).normal(0.0, 1.5, image.shape)
    frame = np.clip(noisy + 0.5, 0, 255).astype(np.uint8)
    detector = TagDetector()
    found = detector.detect(frame)
    assert 3 not in found.ids.tolist() and found.count == 5
    # The track's prediction: a pixel off and a little turned.
    predicted = {3: truth[3] + np.array([0.8, -0.6]), 4: truth[4], 9: truth[3]}
    guided = detector.detect_guided(frame, predicted, found)
    assert guided.ids.tolist() == [3]     # 4 was found already; 9 is not what is there
    error = np.linalg.norm(guided.corners[0] - truth[3], axis=1).max()
    assert error < 0.6


def test_a_motion_blurred_tag_is_fitted_where_its_track_expects_it():
    # 0.3 m/s over 45 ms and JPEG 70: about 8 px of smear, no edge left to fit.
    tags = scattered_tags(count=6, seed=8, speed=0.3)
    effects = dataclasses.replace(BASE, exposure_s=0.045, jpeg_quality=70)
    image, truth = detect_frame(effects, tags)
    detector = TagDetector()
    found = detector.detect(image)
    assert found.count <= 2
    wanted = [i for i in range(6) if i not in found.ids.tolist()]
    # The tracks' predictions: a pixel off; their motion along each tag's path.
    predicted = {i: truth[i] + np.array([0.7, -0.7]) for i in wanted}
    motion = {i: np.array([math.cos(tags[i].theta), -math.sin(tags[i].theta)]) for i in wanted}
    guided = detector.detect_guided(image, predicted, found, motion)
    assert sorted(guided.ids.tolist()) == wanted
    errors = [np.linalg.norm(c - truth[i], axis=1).max()
              for i, c in zip(guided.ids, guided.corners)]
    print(f'motion blur, guided fit: corner errors {np.round(errors, 2)} px')
    assert max(errors) < 0.3
    # Where a track expects another id than the tag there: nothing.
    wrong = {9: truth[wanted[0]]}
    assert detector.detect_guided(image, wrong, found, {9: motion[wanted[0]]}).count == 0


def test_guided_search_finds_nothing_on_empty_floor():
    renderer = SceneRenderer(VIEW)
    frame = renderer.render([], BASE, np.random.default_rng(1))
    square = np.array([[600.0, 340.0], [625.0, 340.0], [625.0, 365.0], [600.0, 365.0]])
    assert TagDetector().detect_guided(frame, {2: square}, Detections.empty()).count == 0


def test_renderer_and_calibration_share_the_lens_model():
    renderer = SceneRenderer(VIEW)
    coefficients = (-0.15, 0.03)
    calibration = CameraCalibration(
        camera='top', image_size=(1280, 720), image_to_arena=np.eye(3),
        reprojection_rms_mm=0.0, reprojection_max_mm=0.0, reference_ids=(), created='',
        camera_matrix=VIEW.camera_matrix, dist_coeffs=np.array([*coefficients, 0.0, 0.0, 0.0]))
    ideal = np.array([[10.0, 12.0], [640.0, 360.0], [1200.0, 700.0]])
    distorted = renderer.distort(ideal, coefficients)
    assert calibration.distort(ideal) == pytest.approx(distorted, abs=1e-6)
    assert calibration.undistort(distorted) == pytest.approx(ideal, abs=0.05)


@pytest.mark.parametrize('field, value, match', [
    ('noise_sigma', -1.0, 'noise_sigma must be >= 0'),
    ('gain', 0.0, 'gain must be > 0'),
    ('jpeg_quality', 101, 'jpeg_quality must be 0'),
    ('dist_coeffs', (0.1, 0.0, 0.0), 'dist_coeffs must be'),
    ('exposure_s', -0.01, 'exposure_s must be >= 0'),
])
def test_impossible_effects_are_refused(field, value, match):
    with pytest.raises(TrackerError, match=match):
        Effects(**{field: value})
