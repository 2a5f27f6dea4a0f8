"""Tag detection and corner refinement on synthetic frames with known corners."""

from __future__ import annotations

import math

import cv2
import numpy as np
from overhead_tracker.detection import as_gray, EdgeRefiner, TagDetector
from overhead_tracker.errors import DetectionError, TrackerError
from overhead_tracker.synthetic import Effects, Occluder, overhead_view, SceneRenderer, TagPose
import pytest
from scenes import scattered_tags

EFFECTS = {
    'clean': Effects(blur_sigma_px=0.6, noise_sigma=0.0),
    'blur': Effects(blur_sigma_px=1.0, noise_sigma=1.0),
    'noise': Effects(blur_sigma_px=0.8, noise_sigma=6.0),
    'uneven light': Effects(blur_sigma_px=0.8, noise_sigma=2.0, light_gradient=0.6,
                            vignetting=0.5),
}


def corner_errors(detector: TagDetector, image: np.ndarray, truth: np.ndarray):
    detections = detector.detect(image)
    assert len(set(detections.ids.tolist())) == detections.count, 'duplicate detections'
    assert set(detections.ids.tolist()) <= set(range(truth.shape[0])), 'invented tag ids'
    errors = np.concatenate([np.linalg.norm(c - truth[i], axis=1)
                             for i, c in zip(detections.ids, detections.corners)])
    return detections.count, errors


@pytest.mark.parametrize('tilt_deg', [0.0, 12.0])
@pytest.mark.parametrize('effect', sorted(EFFECTS))
def test_all_tags_found_with_subpixel_corners_better_than_cornersubpix(effect, tilt_deg):
    view = overhead_view(1280, 720, (2.0, 1.5), tilt_deg=tilt_deg)
    renderer = SceneRenderer(view)
    tags = scattered_tags()
    image = renderer.render(tags, EFFECTS[effect], np.random.default_rng(1))
    truth = renderer.true_corners(tags)
    found, edge = corner_errors(TagDetector(refine='edge'), image, truth)
    _, subpix = corner_errors(TagDetector(refine='subpix'), image, truth)
    assert found == len(tags)
    rms_edge = math.sqrt(np.mean(edge ** 2))
    rms_subpix = math.sqrt(np.mean(subpix ** 2))
    print(f'{effect}, tilt {tilt_deg}: corner RMS edge {rms_edge:.3f} px, '
          f'subpix {rms_subpix:.3f} px')
    assert rms_edge < 0.4
    assert np.median(edge) < 0.25
    assert rms_edge < 0.7 * rms_subpix


def test_edge_fit_recovers_corners_started_well_inside_the_tag():
    # Where a contour of a blurred tag lies (OpenCV 4.11's aruco then leaves such tags to the
    # re-reading of its rejected candidates): the profiles reach past the border onto data.
    view = overhead_view(1280, 720, (2.0, 1.5), tilt_deg=12.0)
    renderer = SceneRenderer(view)
    tags = scattered_tags()
    image = renderer.render(tags, EFFECTS['blur'], np.random.default_rng(1))
    truth = renderer.true_corners(tags)
    centres = truth.mean(axis=1, keepdims=True)
    inside = truth - 1.5 * (truth - centres) / np.linalg.norm(truth - centres, axis=2,
                                                              keepdims=True)
    refined = EdgeRefiner(cells=8).refine(as_gray(image), inside)
    errors = np.linalg.norm(refined - truth, axis=2)
    print(f'edge fit from 1.5 px inside: median {np.median(errors):.3f} px, '
          f'max {errors.max():.3f} px')
    assert np.median(errors) < 0.3 and errors.max() < 0.75   # 1.5 px before


def test_partly_occluded_tag_is_missed_or_right_never_wrong():
    view = overhead_view(1280, 720, (2.0, 1.5))
    renderer = SceneRenderer(view)
    tags = scattered_tags(count=6, seed=3)
    truth = renderer.true_corners(tags)
    rng = np.random.default_rng(2)
    for k, corner in enumerate(truth[:, 1]):
        # A disc over one corner of tag k, growing with k.
        occluder = Occluder(u=float(corner[0]), v=float(corner[1]), radius_px=2.0 + 1.5 * k)
        image = renderer.render(tags, Effects(occluders=(occluder,)), rng)
        detections = TagDetector().detect(image)
        assert set(detections.ids.tolist()) <= set(range(len(tags)))
        for tag_id, corners in zip(detections.ids, detections.corners):
            error = np.linalg.norm(corners - truth[tag_id], axis=1).max()
            assert error < (1.5 if tag_id == k else 0.6), f'tag {tag_id} corners off by {error}'


def test_other_dictionaries_are_configurable():
    view = overhead_view(640, 480, (2.0, 1.5))
    renderer = SceneRenderer(view, dictionary='4x4_50')
    tags = [TagPose(7, 1.0, 0.75, 0.4, 0.12), TagPose(3, 0.5, 0.5, -1.0, 0.12)]
    detections = TagDetector('4x4_50').detect(renderer.render(tags))
    assert sorted(detections.ids.tolist()) == [3, 7]
    assert TagDetector('apriltag_36h11').detect(renderer.render(tags)).count == 0


def test_bgr_and_16_bit_frames_are_accepted():
    view = overhead_view(640, 480, (2.0, 1.5))
    image = SceneRenderer(view).render([TagPose(5, 1.0, 0.75, 0.0, 0.1)])
    detector = TagDetector()
    assert detector.detect(cv2.cvtColor(image, cv2.COLOR_GRAY2BGR)).ids.tolist() == [5]
    assert detector.detect(image.astype(np.uint16) << 8).ids.tolist() == [5]


@pytest.mark.parametrize('frame, match', [
    (np.zeros((0, 0), np.uint8), 'empty'),
    ('not an image', 'empty or not an array'),
    (np.zeros((4, 4, 2), np.uint8), 'shape'),
    (np.zeros((4, 4), np.float32), 'dtype float32'),
])
def test_malformed_frames_raise_detection_error(frame, match):
    with pytest.raises(DetectionError, match=match):
        as_gray(frame)


def test_a_single_small_threshold_window_still_finds_the_tags():
    view = overhead_view(1280, 720, (2.0, 1.5))
    renderer = SceneRenderer(view)
    tags = scattered_tags(seed=5)
    image = renderer.render(tags, EFFECTS['noise'], np.random.default_rng(3))
    found, errors = corner_errors(TagDetector(threshold_windows=(5,)), image,
                                  renderer.true_corners(tags))
    assert found >= 19 and np.median(errors) < 0.25
    with pytest.raises(TrackerError, match='threshold_windows must be odd'):
        TagDetector(threshold_windows=(4,))


def test_unknown_dictionary_and_refinement_are_rejected():
    with pytest.raises(TrackerError, match='unknown tag dictionary "apriltag_99"'):
        TagDetector('apriltag_99')
    with pytest.raises(TrackerError, match='unknown corner refinement "magic"'):
        TagDetector(refine='magic')


def test_empty_floor_gives_no_detections():
    view = overhead_view(640, 480, (2.0, 1.5))
    detections = TagDetector().detect(SceneRenderer(view).render([], Effects(noise_sigma=5)))
    assert detections.count == 0 and detections.corners.shape == (0, 4, 2)
