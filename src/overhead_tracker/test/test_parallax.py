"""Tag height: raised robot tags corrected for parallax from the camera's pose."""

from __future__ import annotations

import math

from arenas import make_arena
import numpy as np
from overhead_tracker.calibration import estimate_calibration, ReferenceAccumulator
from overhead_tracker.detection import Detections, TagDetector
from overhead_tracker.measurement import measure_tags, MeasurementSettings
from overhead_tracker.pipeline import CameraFrame, TrackingPipeline
from overhead_tracker.synthetic import (Effects, overhead_view, reference_poses,
                                        robot_tag_poses, SceneRenderer, TagPose)
from scenes import circle_fleet

HEIGHT_M = 0.045  # a micro-car, tag on its roof


def off_centre_view():
    """Return a camera 2.4 m up, its nadir 0.9 m off the arena's middle (past its edge)."""
    return overhead_view(1280, 720, (2.0, 1.5), tilt_deg=20.0)


def exact_calibration(arena, view, intrinsics=True):
    corners = {tag.tag_id: view.project(tag.corners()) for tag in arena.reference_tags.values()}
    return estimate_calibration('top', (1280, 720), corners, arena,
                                camera_matrix=view.camera_matrix if intrinsics else None,
                                dist_coeffs=np.zeros(5) if intrinsics else None)


def test_the_camera_centre_comes_from_the_homography_and_the_intrinsics():
    arena = make_arena(robots=1)
    view = off_centre_view()
    np.testing.assert_allclose(exact_calibration(arena, view).camera_centre(), view.eye,
                               atol=1e-6)
    assert exact_calibration(arena, view, intrinsics=False).camera_centre() is None


def test_exact_corners_of_a_raised_tag_give_its_exact_floor_position():
    arena = make_arena(robots=1)
    view = off_centre_view()
    tag = TagPose(tag_id=0, x=1.7, y=1.2, theta=0.4, size_m=0.04, height_m=HEIGHT_M)
    corners = SceneRenderer(view).true_corners([tag])
    detections = Detections(ids=np.array([0]), corners=corners)
    settings = MeasurementSettings()
    corrected, = measure_tags(detections, exact_calibration(arena, view), settings,
                              np.array([HEIGHT_M]))
    assert math.hypot(corrected.x - tag.x, corrected.y - tag.y) < 1e-6
    assert abs(corrected.theta - tag.theta) < 1e-6
    on_floor, = measure_tags(detections, exact_calibration(arena, view), settings)
    assert math.hypot(on_floor.x - tag.x, on_floor.y - tag.y) > 0.01
    # Without intrinsics the camera's position is unknown: no correction.
    plain, = measure_tags(detections, exact_calibration(arena, view, intrinsics=False),
                          settings, np.array([HEIGHT_M]))
    assert (plain.x, plain.y) == (on_floor.x, on_floor.y)


def _measured_errors(arena, frames, truths, calibration):
    pipeline = TrackingPipeline(arena, ['top'], TagDetector(), {'top': calibration})
    errors = []
    for k, (frame, truth) in enumerate(zip(frames, truths)):
        result = pipeline.process([CameraFrame('top', frame, int(k * 1e9 / 30))])
        for measurement in result.measurements:
            errors.append(np.linalg.norm(measurement.position
                                         - truth.positions[measurement.robot_id]))
    return np.asarray(errors)


def test_rendered_raised_tags_are_placed_within_a_millimetre_on_an_off_centre_camera():
    raised = make_arena(robots=20, robot_defaults={'tag_size_m': 0.04, 'tag_height_m': HEIGHT_M})
    flat = make_arena(robots=20)
    view = off_centre_view()
    renderer = SceneRenderer(view, raised.dictionary)
    fleet = circle_fleet()
    rng = np.random.default_rng(5)
    frames, truths = [], []
    for k in range(6):
        truth = fleet.at(k / 30)
        tags = reference_poses(raised) + robot_tag_poses(
            raised, truth.ids, truth.positions[:, 0], truth.positions[:, 1], truth.theta)
        frames.append(renderer.render(tags, Effects(), rng))
        truths.append(truth)
    accumulator = ReferenceAccumulator(raised)
    detector = TagDetector()
    for frame in frames:
        accumulator.add(detector.detect(frame))
    calibration = estimate_calibration('top', (1280, 720), accumulator.mean_corners(), raised,
                                       camera_matrix=view.camera_matrix,
                                       dist_coeffs=np.zeros(5))
    centre = calibration.camera_centre()
    assert centre is not None and np.linalg.norm(centre - view.eye) < 0.01
    corrected = _measured_errors(raised, frames, truths, calibration)
    uncorrected = _measured_errors(flat, frames, truths, calibration)
    print(f'raised tags: corrected {np.sqrt(np.mean(corrected ** 2)) * 1e3:.3f} mm RMS, '
          f'{corrected.max() * 1e3:.3f} mm max; uncorrected '
          f'{np.sqrt(np.mean(uncorrected ** 2)) * 1e3:.2f} mm RMS')
    assert corrected.size >= 0.95 * 20 * len(frames)
    assert np.sqrt(np.mean(corrected ** 2)) < 0.5e-3
    assert corrected.max() < 1e-3
    assert np.sqrt(np.mean(uncorrected ** 2)) > 5e-3
