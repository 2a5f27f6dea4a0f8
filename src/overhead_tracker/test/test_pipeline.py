"""The whole pipeline on synthetic recordings with known ground truth."""

from __future__ import annotations

from dataclasses import replace
import math
import re

from arenas import make_arena
import numpy as np
from overhead_tracker.calibration import CameraCalibration
from overhead_tracker.detection import TagDetector
from overhead_tracker.errors import TrackerError
from overhead_tracker.filtering import FilterSettings
from overhead_tracker.measurement import MeasurementSettings
from overhead_tracker.pipeline import CameraFrame, PipelineSettings, TrackingPipeline
from overhead_tracker.synthetic import Effects, GroundTruth, Occluder, overhead_view
import pytest
from scenes import circle_fleet, record
from swarm_msgs_py.angles import wrap_angle

FPS = 60.0
HARSH = Effects(blur_sigma_px=0.8, noise_sigma=3.0, light_gradient=0.4, vignetting=0.4)


def run(pipeline, recording, camera='top', skip=0):
    results = []
    for frame, stamp in zip(recording.frames, recording.stamps_ns):
        results.append(pipeline.process([CameraFrame(camera, frame, stamp)]))
    return results


def rms(values):
    return math.sqrt(float(np.mean(np.square(values))))


@pytest.mark.parametrize('tilt_deg', [0.0, 10.0])
def test_poses_headings_and_velocities_match_ground_truth(tilt_deg):
    arena = make_arena(robots=20)
    view = overhead_view(1280, 720, arena.size_m, margin_m=0.03, tilt_deg=tilt_deg)
    fleet = circle_fleet()
    recording = record(arena, view, fleet.at, count=60, fps=FPS, effects=HARSH)
    pipeline = TrackingPipeline(arena, ['top'], TagDetector(),
                                settings=PipelineSettings(calibration_frames=5))
    results = run(pipeline, recording)
    assert [r.calibrated != [] for r in results[:6]] == [False] * 4 + [True, False]
    position, heading, velocity = [], [], []
    measured = 0
    for result, truth in zip(results[10:], recording.truths[10:]):
        ids = [e.robot_id for e in result.estimates]
        assert len(ids) == len(set(ids))
        measured += len(result.measurements)
        for estimate in result.estimates:
            position.append(np.linalg.norm(estimate.position - truth.positions[estimate.robot_id]))
            heading.append(wrap_angle(estimate.theta - truth.theta[estimate.robot_id]))
            velocity.append(np.linalg.norm(estimate.velocity
                                           - truth.velocities[estimate.robot_id]))
    rate = measured / (20 * len(results[10:]))
    print(f'tilt {tilt_deg}: detection {rate:.3f}, position {rms(position) * 1e3:.3f} mm RMS, '
          f'heading {math.degrees(rms(heading)):.2f} deg RMS, velocity median '
          f'{np.median(velocity) * 1e3:.1f} mm/s')
    assert rate >= 0.99
    assert rms(position) < 0.4e-3
    assert math.degrees(rms(heading)) < 1.0
    assert np.median(velocity) < 0.010


def test_occluded_robot_coasts_then_is_lost_then_comes_back_fresh():
    arena = make_arena(robots=3)
    view = overhead_view(1280, 720, arena.size_m)

    def still(t):
        return GroundTruth(ids=np.arange(3), positions=np.array([[0.5, 0.5], [1.0, 0.8],
                                                                 [1.5, 1.0]]),
                           velocities=np.zeros((3, 2)), theta=np.array([0.0, 1.0, 2.0]))

    hidden = range(20, 60)

    def hand_over_robot_1(k, renderer, tags):
        if k not in hidden:
            return Effects()
        centre = view.project(np.array([[1.0, 0.8]]))[0]
        return Effects(occluders=(Occluder(float(centre[0]), float(centre[1]), 30.0),))

    recording = record(arena, view, still, count=80, fps=60.0, effects_at=hand_over_robot_1)
    settings = PipelineSettings(calibration_frames=5,
                                filtering=FilterSettings(lost_timeout_s=0.25))
    pipeline = TrackingPipeline(arena, ['top'], TagDetector(), settings=settings)
    results = run(pipeline, recording)
    for k, result in enumerate(results[10:], start=10):
        ids = [e.robot_id for e in result.estimates]
        unseen_s = (k - hidden.start + 1) / 60.0 if k in hidden else 0.0
        if (k in hidden and unseen_s > 0.25) or k == hidden.stop:
            # Lost; and back at hidden.stop as a fresh track, reported from its second frame.
            assert ids == [0, 2], f'frame {k}: robot 1 should be lost'
        else:
            assert ids == [0, 1, 2], f'frame {k}: {ids}'
        if k in hidden and 1 in ids:
            # Coasting: still where it was, never measured in this frame.
            assert 1 not in [m.robot_id for m in result.measurements]
    assert any(result.lost == [1] for result in results)
    back = pipeline.tracks.track(1)
    assert back is not None and back.updates == 80 - hidden.stop


def two_camera_setup(border_feather_px):
    references = [(0.06, 0.06), (1.0, 0.06), (1.94, 0.06), (1.94, 1.44), (1.0, 1.44),
                  (0.06, 1.44)]
    arena = make_arena(robots=1, references=references)
    # Each camera turned a quarter turn, its long side along y, over half the arena and a
    # 30 cm overlap in the middle.
    left = overhead_view(1280, 720, arena.size_m, region=(0.0, 0.0, 1.15, 1.5), margin_m=0.02,
                         up=(1.0, 0.0, 0.0))
    right = overhead_view(1280, 720, arena.size_m, region=(0.85, 0.0, 2.0, 1.5), margin_m=0.02,
                          up=(1.0, 0.0, 0.0))

    def crossing(t):
        return GroundTruth(ids=np.array([0]), positions=np.array([[0.6 + 0.4 * t, 0.75]]),
                           velocities=np.array([[0.4, 0.0]]), theta=np.array([0.0]))

    recordings = {name: record(arena, view, crossing, count=60, fps=30.0, seed=i,
                               effects=Effects(noise_sigma=1.0))
                  for i, (name, view) in enumerate((('left', left), ('right', right)))}
    settings = PipelineSettings(calibration_frames=3,
                                measurement=MeasurementSettings(
                                    border_feather_px=border_feather_px))
    pipeline = TrackingPipeline(arena, ['left', 'right'], TagDetector(), settings=settings)
    for k in range(3):
        pipeline.process([CameraFrame(name, recordings[name].frames[k], k)
                          for name in ('left', 'right')])
    # The right camera's calibration disagrees with the left by 0.8 mm along x, as two real
    # calibrations can: the hand-over must not show it as a jump.
    calibration = pipeline.calibration('right')
    assert isinstance(calibration, CameraCalibration)
    shift = np.array([[1.0, 0.0, 0.8e-3], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]])
    pipeline.set_calibration(replace(calibration,
                                     image_to_arena=shift @ calibration.image_to_arena))
    return pipeline, recordings, crossing


def cross_the_overlap(feather):
    pipeline, recordings, crossing = two_camera_setup(feather)
    errors, seen_by_both = [], 0
    for k in range(3, 60):
        stamp = recordings['left'].stamps_ns[k]
        result = pipeline.process([CameraFrame(name, recordings[name].frames[k], stamp)
                                   for name in ('left', 'right')])
        assert [m.robot_id for m in result.measurements] == [0]
        assert [e.robot_id for e in result.estimates] == [0]
        seen_by_both += len(result.measurements[0].cameras) == 2
        errors.append(result.measurements[0].position - crossing(stamp * 1e-9).positions[0])
    errors_mm = np.array(errors) * 1e3
    steps = np.linalg.norm(np.diff(errors_mm, axis=0), axis=1)
    print(f'feather {feather} px: {seen_by_both} frames seen by both, largest step of the '
          f'error {steps.max():.3f} mm, largest error {np.abs(errors_mm).max():.3f} mm')
    assert 5 <= seen_by_both <= 50
    assert np.abs(errors_mm).max() < 1.2
    return float(steps.max())


def test_two_cameras_give_one_state_per_robot_and_no_jump_in_the_overlap():
    # Without the fade, the 0.8 mm disagreement shows as a step when a view ends.
    plain = cross_the_overlap(0.0)
    feathered = cross_the_overlap(60.0)
    assert plain > 0.4
    assert feathered < 0.35
    assert feathered < 0.6 * plain


def test_uncalibrated_and_wrong_size_frames_are_reported_not_tracked():
    arena = make_arena(robots=2)
    view = overhead_view(1280, 720, arena.size_m)
    recording = record(arena, view, circle_fleet(2).at, count=3, fps=30.0)
    pipeline = TrackingPipeline(arena, ['top'], TagDetector(),
                                settings=PipelineSettings(calibration_frames=2))
    first = pipeline.process([CameraFrame('top', recording.frames[0], 0)])
    assert first.cameras[0].error == 'camera top: not calibrated yet'
    assert first.cameras[0].detections.count == 6 and first.estimates == []
    pipeline.process([CameraFrame('top', recording.frames[1], 1)])
    assert pipeline.calibration('top') is not None
    small = recording.frames[2][:240, :320]
    result = pipeline.process([CameraFrame('top', small, 2)])
    assert 'frame is 320x240 but the calibration is for 1280x720' in result.cameras[0].error
    bad = pipeline.process([CameraFrame('top', np.zeros((2, 2), np.float64), 3)])
    assert 'dtype float64' in bad.cameras[0].error
    repeated = pipeline.process([CameraFrame('top', recording.frames[2], 3)])
    assert 'not newer than the previous one' in repeated.cameras[0].error
    unknown = pipeline.process([CameraFrame('side', recording.frames[2], 4)])
    assert unknown.cameras[0].error == 'unknown camera "side"'


def test_calibrate_all_reports_every_camera_and_uses_the_new_calibrations():
    arena = make_arena(robots=2)
    view = overhead_view(1280, 720, arena.size_m)
    recording = record(arena, view, circle_fleet(2).at, count=2, fps=30.0)
    pipeline = TrackingPipeline(arena, ['top', 'side'], TagDetector(),
                                settings=PipelineSettings(calibration_frames=5))
    assert pipeline.calibrations() == []
    run(pipeline, recording)
    ok, report = pipeline.calibrate_all()
    assert not ok
    top, side = report.split('; ')
    assert re.fullmatch(r'top: \d+\.\d{3} mm RMS, \d+\.\d{3} mm max over tags '
                        r'\[500, 501, 502, 503\]', top)
    assert side == 'camera side: no frame seen yet'
    assert [c.camera for c in pipeline.calibrations()] == ['top']
    assert pipeline.calibrations()[0].reprojection_rms_mm < 0.5


def test_frames_without_reference_tags_explain_why_there_is_no_calibration():
    arena = make_arena(robots=1)
    view = overhead_view(640, 480, arena.size_m, region=(0.5, 0.5, 1.5, 1.0), margin_m=0.0)
    recording = record(arena, view, circle_fleet(1).at, count=2, fps=30.0)
    pipeline = TrackingPipeline(arena, ['top'], TagDetector(),
                                settings=PipelineSettings(calibration_frames=2))
    results = run(pipeline, recording)
    assert '0 reference tag(s) seen [], need 2' in results[-1].cameras[0].error


def test_a_tag_id_seen_twice_in_one_frame_is_not_used():
    arena = make_arena(robots=3)
    view = overhead_view(1280, 720, arena.size_m)

    def twins(t):
        return GroundTruth(ids=np.array([1, 1, 2]),
                           positions=np.array([[0.5, 0.5], [1.5, 1.0], [1.0, 0.75]]),
                           velocities=np.zeros((3, 2)), theta=np.zeros(3))

    recording = record(arena, view, twins, count=4, fps=30.0)
    pipeline = TrackingPipeline(arena, ['top'], TagDetector(),
                                settings=PipelineSettings(calibration_frames=2))
    result = run(pipeline, recording)[-1]
    assert result.cameras[0].error == 'camera top: tag ids [1] seen twice in one frame; not used'
    assert [e.robot_id for e in result.estimates] == [2]


def test_one_frame_per_camera_per_step():
    pipeline = TrackingPipeline(make_arena(), ['top'], TagDetector())
    frame = CameraFrame('top', np.zeros((10, 10), np.uint8), 0)
    with pytest.raises(TrackerError, match='one frame per camera'):
        pipeline.process([frame, frame])
    with pytest.raises(TrackerError, match='at least one frame'):
        pipeline.process([])
    with pytest.raises(TrackerError, match='unique'):
        TrackingPipeline(make_arena(), ['a', 'a'], TagDetector())
