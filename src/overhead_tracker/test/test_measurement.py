"""Tag corners to arena poses with covariance, and robot offsets."""

from __future__ import annotations

import math

import numpy as np
from overhead_tracker.arena import parse_arena, tag_corners
from overhead_tracker.calibration import estimate_calibration
from overhead_tracker.detection import Detections
from overhead_tracker.measurement import measure_tags, MeasurementSettings, robot_measurements
from overhead_tracker.synthetic import overhead_view
import pytest
from swarm_msgs_py.angles import wrap_angle


def calibrated(arena, tilt_deg=10.0):
    view = overhead_view(1280, 720, arena.size_m, tilt_deg=tilt_deg)
    corners = {t.tag_id: view.project(t.corners()) for t in arena.reference_tags.values()}
    return view, estimate_calibration('top', (1280, 720), corners, arena)


def detections_of(view, poses):
    ids = np.array([p[0] for p in poses])
    corners = np.stack([view.project(tag_corners(x, y, theta, size))
                        for _, x, y, theta, size in poses])
    return Detections(ids=ids, corners=corners)


@pytest.mark.parametrize('theta', [0.0, 0.7, math.pi - 0.01, -math.pi + 0.01, -2.0])
def test_exact_corners_give_the_exact_pose_and_heading_of_the_top_edge(arena, theta):
    view, calibration = calibrated(arena)
    tags = measure_tags(detections_of(view, [(3, 0.8, 0.4, theta, 0.04)]), calibration,
                        MeasurementSettings())
    assert len(tags) == 1
    # Exact up to findHomography's own precision (well under a micrometre).
    assert tags[0].x == pytest.approx(0.8, abs=1e-7)
    assert tags[0].y == pytest.approx(0.4, abs=1e-7)
    assert wrap_angle(tags[0].theta - theta) == pytest.approx(0.0, abs=1e-6)


def test_covariance_is_positive_definite_and_grows_towards_the_image_border(arena):
    view, calibration = calibrated(arena, tilt_deg=0.0)
    settings = MeasurementSettings(border_feather_px=60.0)
    # The view ends 5 cm beyond the arena: y = -3.5 cm is 7 px from the image border.
    tags = measure_tags(detections_of(view, [(1, 1.0, 0.75, 0.0, 0.04),
                                             (2, 1.0, -0.035, 0.0, 0.04)]), calibration, settings)
    centre, edge = tags
    assert np.all(np.linalg.eigvalsh(centre.covariance) > 0)
    assert edge.covariance[0, 0] > 10 * centre.covariance[0, 0]
    # About (0.2 px * 2 mm/px)^2 / 4 at the centre.
    assert 1e-8 < centre.covariance[0, 0] < 1e-7
    plain = measure_tags(detections_of(view, [(2, 1.0, -0.035, 0.0, 0.04)]), calibration,
                         MeasurementSettings(border_feather_px=0.0))
    assert plain[0].covariance[0, 0] == pytest.approx(centre.covariance[0, 0], rel=0.2)


def test_robot_offsets_move_the_centre_and_turn_the_heading():
    document_robot = {'id': 4, 'tag_size_m': 0.04, 'heading_offset_rad': math.pi / 2,
                      'tag_offset_m': [0.02, 0.0]}
    arena = parse_arena({'arena': {'size_m': [2.0, 1.5]},
                         'reference_tags': [{'id': 500 + i, 'x': x, 'y': y, 'size_m': 0.08}
                                            for i, (x, y) in enumerate(
                                                [(0.06, 0.06), (1.94, 0.06), (1.94, 1.44)])],
                         'robots': [document_robot]})
    view, calibration = calibrated(arena)
    # Tag heading 0 (top edge to +x) and offset pi/2: the robot faces +y, and its tag sits
    # 2 cm ahead of its centre, so the centre is 2 cm towards -y of the tag.
    seen = [(4, 1.0, 0.7, 0.0, 0.04), (500, 0.06, 0.06, 0.0, 0.08)]
    tags = measure_tags(detections_of(view, seen), calibration, MeasurementSettings())
    robots = robot_measurements(tags, arena, t=1.5)
    assert [r.robot_id for r in robots] == [4]
    robot = robots[0]
    assert robot.theta == pytest.approx(math.pi / 2, abs=1e-6)
    np.testing.assert_allclose(robot.position, [1.0, 0.68], atol=1e-7)
    assert robot.t == 1.5 and robot.cameras == ('top',)
    assert robot.position_cov[0, 0] > tags[0].covariance[0, 0]   # heading noise on the lever


def test_wrap_angle_stays_in_half_open_interval():
    assert wrap_angle(math.pi) == pytest.approx(math.pi)
    assert wrap_angle(-math.pi) == pytest.approx(math.pi)
    assert wrap_angle(3 * math.pi / 2) == pytest.approx(-math.pi / 2)
