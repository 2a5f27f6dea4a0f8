"""The tracking pipeline: frames of one or more cameras in, filtered robot states out.

Pure module (no rclpy): the tracker node and the offline ``track`` command both drive it.
One ``process`` call is one fusion step: the latest frame of each camera, detected, mapped to
the arena with that camera's calibration, fused per robot and fed to the filters. Times are the
frames' capture times (ns in, s inside).
"""

from __future__ import annotations

from collections import deque
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
import math
from typing import Any

import numpy as np
import numpy.typing as npt

from overhead_tracker.arena import Arena, tag_corners
from overhead_tracker.calibration import (CameraCalibration, estimate_calibration,
                                          ReferenceAccumulator)
from overhead_tracker.detection import Detections, TagDetector
from overhead_tracker.errors import CalibrationError, DetectionError, TrackerError
from overhead_tracker.filtering import FilterSettings, RobotEstimate, TrackSet
from overhead_tracker.fusion import fuse
from overhead_tracker.measurement import (measure_tags, MeasurementSettings,
                                          parallax_factors, robot_measurements,
                                          RobotMeasurement, TagPose)

FloatArray = npt.NDArray[np.float64]
# Time step of the tracks' prediction that gives a missing tag's image velocity, s.
_MOTION_DT_S = 0.01


@dataclass(frozen=True)
class CameraFrame:
    """One frame of one camera.

    Attributes:
        camera: Camera name.
        image: Grey or BGR image, uint8.
        stamp_ns: Capture time, ns (site clock for live cameras, media time for files).
        index: Frame number from this camera's start.

    """

    camera: str
    image: npt.NDArray[Any]
    stamp_ns: int
    index: int = 0


@dataclass(frozen=True)
class CameraResult:
    """What one camera's frame gave in a step.

    Attributes:
        camera: Camera name.
        stamp_ns: The frame's capture time, ns.
        detections: Every tag found, pixel corners.
        tags: Arena poses of those tags (empty while the camera is not calibrated).
        error: Why the frame gave no poses, or None.

    """

    camera: str
    stamp_ns: int
    detections: Detections
    tags: list[TagPose]
    error: str | None = None


@dataclass(frozen=True)
class StepResult:
    """One fusion step's outcome.

    Attributes:
        stamp_ns: Time of the step (newest frame's capture time), ns.
        cameras: Per camera results.
        measurements: Fused robot measurements fed to the filters.
        estimates: Filtered states of every tracked robot at the step time, by id.
        lost: Robots that became lost in this step.
        calibrated: Calibrations newly estimated in this step.
        refused: Robots whose measurement the filter did not use, with why ('stale': a
            frame older than the robot's state, 'gated': an outlier).

    """

    stamp_ns: int
    cameras: list[CameraResult]
    measurements: list[RobotMeasurement]
    estimates: list[RobotEstimate]
    lost: list[int]
    calibrated: list[CameraCalibration] = field(default_factory=list)
    refused: dict[int, str] = field(default_factory=dict)


@dataclass(frozen=True)
class PipelineSettings:
    """Settings of the pipeline beyond the detector.

    Attributes:
        measurement: Noise model of tag poses.
        filtering: Per-robot filter tuning.
        calibration_frames: Frames of reference-tag corners averaged per calibration.
        min_reference_tags: Fewest reference tags for a calibration.
        auto_calibrate: Estimate a calibration from the reference tags when a camera has none.
        guided_search: Look for each tracked robot's tag where its track predicts it when the
            full-frame detection misses it (``TagDetector.detect_guided``), and for robots not
            tracked yet as dark blobs (``TagDetector.detect_blobs``).
        readout_s: Rolling shutter of the cameras: time from the first to the last row, s
            (frames stamped at their middle row); each tag is measured at its row's time.
            0: global shutter.

    """

    measurement: MeasurementSettings = field(default_factory=MeasurementSettings)
    filtering: FilterSettings = field(default_factory=FilterSettings)
    calibration_frames: int = 10
    min_reference_tags: int = 2
    auto_calibrate: bool = True
    guided_search: bool = True
    readout_s: float = 0.0


class TrackingPipeline:
    """Detect, map, fuse and filter: see the module docstring."""

    def __init__(self, arena: Arena, cameras: Sequence[str], detector: TagDetector,
                 calibrations: Mapping[str, CameraCalibration] | None = None,
                 settings: PipelineSettings | None = None,
                 intrinsics: Mapping[str, tuple[FloatArray, FloatArray]] | None = None) -> None:
        if not cameras:
            raise TrackerError('the pipeline needs at least one camera')
        if len(set(cameras)) != len(cameras):
            raise TrackerError(f'camera names must be unique, got {list(cameras)}')
        self.arena = arena
        self.cameras = tuple(cameras)
        self.detector = detector
        self.settings = settings if settings is not None else PipelineSettings()
        self._calibrations: dict[str, CameraCalibration] = {}
        for name, calibration in (calibrations or {}).items():
            if name in self.cameras:
                self._calibrations[name] = calibration
        # Lens per camera (calibrate_intrinsics) for a camera without a calibration yet.
        self._intrinsics = dict(intrinsics or {})
        self.tracks = TrackSet(self.settings.filtering)
        self._history: dict[str, deque[Detections]] = {
            name: deque(maxlen=self.settings.calibration_frames) for name in self.cameras}
        self._image_size: dict[str, tuple[int, int]] = {}
        self._last_stamp: dict[str, int] = {}
        self.calibration_errors: dict[str, str] = {}
        self.last_stamp_ns: int | None = None

    def calibration(self, camera: str) -> CameraCalibration | None:
        """Return the calibration in use for a camera, or None."""
        return self._calibrations.get(camera)

    def calibrations(self) -> list[CameraCalibration]:
        """Return the calibrations in use, in camera order (cameras without one left out)."""
        return [self._calibrations[n] for n in self.cameras if n in self._calibrations]

    def set_calibration(self, calibration: CameraCalibration) -> None:
        """Use a calibration (for example one loaded from a file) for its camera."""
        if calibration.camera not in self.cameras:
            raise TrackerError(f'no camera named "{calibration.camera}" in {self.cameras}')
        self._calibrations[calibration.camera] = calibration
        self.calibration_errors.pop(calibration.camera, None)

    def calibrate(self, camera: str) -> CameraCalibration:
        """Re-estimate a camera's homography now from its recent frames and use it.

        Raises:
            CalibrationError: No recent frames or too few reference tags in them.

        """
        if camera not in self.cameras:
            raise CalibrationError(f'no camera named "{camera}" in {self.cameras}')
        history = self._history[camera]
        if not history or camera not in self._image_size:
            raise CalibrationError(f'camera {camera}: no frame seen yet')
        accumulator = ReferenceAccumulator(self.arena)
        for detections in history:
            accumulator.add(detections)
        previous = self._calibrations.get(camera)
        lens = ((previous.camera_matrix, previous.dist_coeffs) if previous is not None
                else self._intrinsics.get(camera, (None, None)))
        calibration = estimate_calibration(
            camera, self._image_size[camera], accumulator.mean_corners(), self.arena,
            self.settings.min_reference_tags, camera_matrix=lens[0], dist_coeffs=lens[1])
        self.set_calibration(calibration)
        return calibration

    def calibrate_all(self) -> tuple[bool, str]:
        """Re-estimate every camera's homography now (``calibrate``); return (all ok, report).

        The report gives, per camera, the reprojection error in mm or why it failed.
        """
        reports, ok = [], True
        for camera in self.cameras:
            try:
                calibration = self.calibrate(camera)
                reports.append(f'{camera}: {calibration.reprojection_rms_mm:.3f} mm RMS, '
                               f'{calibration.reprojection_max_mm:.3f} mm max over tags '
                               f'{list(calibration.reference_ids)}')
            except CalibrationError as error:
                ok = False
                reports.append(str(error))
        return ok, '; '.join(reports)

    def _reference_only(self, detections: Detections) -> Detections:
        keep = np.isin(detections.ids, list(self.arena.reference_tags))
        return Detections(ids=detections.ids[keep], corners=detections.corners[keep])

    def _tag_heights(self, detections: Detections) -> FloatArray:
        """Height above the floor of each detected tag: its robot's, 0 for the others."""
        heights = np.zeros(detections.count)
        for k, tag_id in enumerate(detections.ids.tolist()):
            robot = self.arena.robot(int(tag_id))
            if robot is not None:
                heights[k] = robot.tag_height_m
        return heights

    def _camera_step(self, frame: CameraFrame,
                     calibrated: list[CameraCalibration]) -> CameraResult:
        if frame.camera not in self.cameras:
            return CameraResult(frame.camera, frame.stamp_ns, Detections.empty(), [],
                                f'unknown camera "{frame.camera}"')
        previous = self._last_stamp.get(frame.camera)
        if previous is not None and frame.stamp_ns <= previous:
            return CameraResult(frame.camera, frame.stamp_ns, Detections.empty(), [],
                                f'camera {frame.camera}: frame stamped {frame.stamp_ns} ns is '
                                f'not newer than the previous one ({previous} ns); skipped')
        self._last_stamp[frame.camera] = frame.stamp_ns
        try:
            detections = self.detector.detect(frame.image)
        except DetectionError as error:
            return CameraResult(frame.camera, frame.stamp_ns, Detections.empty(), [],
                                f'camera {frame.camera}: {error}')
        size = (int(frame.image.shape[1]), int(frame.image.shape[0]))
        if self._image_size.get(frame.camera) != size:
            self._history[frame.camera].clear()
            self._image_size[frame.camera] = size
        self._history[frame.camera].append(self._reference_only(detections))
        calibration = self._calibrations.get(frame.camera)
        if calibration is None and self.settings.auto_calibrate and (
                len(self._history[frame.camera]) >= self.settings.calibration_frames):
            try:
                calibration = self.calibrate(frame.camera)
                calibrated.append(calibration)
            except CalibrationError as error:
                self.calibration_errors[frame.camera] = str(error)
        if calibration is None:
            return CameraResult(frame.camera, frame.stamp_ns, detections, [],
                                self.calibration_errors.get(
                                    frame.camera, f'camera {frame.camera}: not calibrated yet'))
        if calibration.image_size != size:
            return CameraResult(frame.camera, frame.stamp_ns, detections, [],
                                f'camera {frame.camera}: frame is {size[0]}x{size[1]} but the '
                                f'calibration is for {calibration.image_size[0]}x'
                                f'{calibration.image_size[1]}')
        if self.settings.guided_search:
            detections = self._search_missing(frame, calibration, detections)
        tags = measure_tags(detections, calibration, self.settings.measurement,
                            self._tag_heights(detections))
        ids = [tag.tag_id for tag in tags]
        repeated = sorted({i for i in ids if ids.count(i) > 1})
        if repeated:
            # Two tags with one id in one view: which is the robot is unknowable; use neither.
            return CameraResult(frame.camera, frame.stamp_ns, detections,
                                [tag for tag in tags if tag.tag_id not in repeated],
                                f'camera {frame.camera}: tag ids {repeated} seen twice in one '
                                f'frame; not used')
        return CameraResult(frame.camera, frame.stamp_ns, detections, tags)

    def _search_missing(self, frame: CameraFrame, calibration: CameraCalibration,
                        detections: Detections) -> Detections:
        """Add the robot tags the full-frame detection missed.

        First where their tracks expect them, then (robots not tracked yet) as dark blobs the
        size of the robot tags found.
        """
        t = frame.stamp_ns * 1e-9
        predicted = self._predicted_corners(calibration, t)
        if predicted:
            # The missing tags' image velocities (px/s) start the smear of the blurred-tag fit.
            motion: dict[int, FloatArray] = {}
            if set(predicted) - set(detections.ids.tolist()):
                later = self._predicted_corners(calibration, t + _MOTION_DT_S)
                motion = {i: (later[i] - corners).mean(axis=0) / _MOTION_DT_S
                          for i, corners in predicted.items() if i in later}
            detections = _joined(detections, self.detector.detect_guided(
                frame.image, predicted, detections, motion))
        wanted = set(self.arena.robots) - set(detections.ids.tolist())
        robots = np.isin(detections.ids, list(self.arena.robots))
        if wanted and robots.any():
            corners = detections.corners[robots]
            side = float(np.median(np.linalg.norm(corners - np.roll(corners, -1, axis=1),
                                                  axis=2)))
            detections = _joined(detections, self.detector.detect_blobs(
                frame.image, side, wanted, detections))
        return detections

    def _predicted_corners(self, calibration: CameraCalibration,
                           t: float) -> dict[int, FloatArray]:
        """Image corners of every tracked robot's tag, predicted by its track to time ``t``.

        The inverse of the measurement: robot pose to tag pose (offsets), tag corners to the
        floor (parallax of a raised tag), through the homography and the lens.
        """
        predicted: dict[int, FloatArray] = {}
        centre = calibration.camera_centre()
        for robot_id in self.tracks.ids:
            robot = self.arena.robot(robot_id)
            track = self.tracks.track(robot_id)
            if robot is None or track is None:
                continue
            estimate = track.estimate(t)
            cos_t, sin_t = math.cos(estimate.theta), math.sin(estimate.theta)
            dx, dy = robot.tag_offset_m
            corners = tag_corners(float(estimate.position[0]) + cos_t * dx - sin_t * dy,
                                  float(estimate.position[1]) + sin_t * dx + cos_t * dy,
                                  estimate.theta - robot.heading_offset_rad, robot.tag_size_m)
            if centre is not None and robot.tag_height_m != 0.0:
                factor = float(parallax_factors(calibration, np.array([robot.tag_height_m]))[0])
                corners = centre[:2] + (corners - centre[:2]) / factor
            predicted[robot_id] = calibration.distort(calibration.to_image(corners))
        return predicted

    def _velocity_of(self, robot_id: int, t: float) -> tuple[FloatArray, FloatArray] | None:
        track = self.tracks.track(robot_id)
        if track is None:
            return None
        estimate = track.estimate(t)
        return estimate.velocity, estimate.covariance[2:, 2:]

    def process(self, frames: Sequence[CameraFrame]) -> StepResult:
        """Run one fusion step over the given frames (at most one per camera)."""
        if not frames:
            raise TrackerError('process() needs at least one frame')
        names = [f.camera for f in frames]
        if len(set(names)) != len(names):
            raise TrackerError(f'one frame per camera per step, got {names}')
        calibrated: list[CameraCalibration] = []
        results = [self._camera_step(frame, calibrated) for frame in frames]
        stamp_ns = max(frame.stamp_ns for frame in frames)
        t = stamp_ns * 1e-9
        measurements: list[RobotMeasurement] = []
        for result in results:
            frame_t = result.stamp_ns * 1e-9
            if self.settings.readout_s == 0.0 or result.camera not in self._image_size:
                measurements.extend(robot_measurements(result.tags, self.arena, frame_t))
                continue
            # Rolling shutter: a tag is seen when its rows are read, not at the frame time.
            rows = self._image_size[result.camera][1]
            for tag in result.tags:
                row = float(tag.corners_px[:, 1].mean())
                offset = (row / max(rows - 1, 1) - 0.5) * self.settings.readout_s
                measurements.extend(robot_measurements([tag], self.arena, frame_t + offset))
        fused = fuse(measurements, t, lambda i: self._velocity_of(i, t))
        refused = self.tracks.update(fused)
        lost = self.tracks.drop_lost(t)
        self.last_stamp_ns = stamp_ns
        return StepResult(stamp_ns=stamp_ns, cameras=results, measurements=fused,
                          estimates=self.tracks.estimates(t), lost=lost, calibrated=calibrated,
                          refused=refused)


def _joined(first: Detections, second: Detections) -> Detections:
    if not second.count:
        return first
    return Detections(ids=np.concatenate((first.ids, second.ids)),
                      corners=np.concatenate((first.corners, second.corners)))
