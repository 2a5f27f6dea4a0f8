"""Arena calibration: the image-to-floor homography of one camera, from reference tags.

(About 400 lines: one camera's calibration, its estimate from the reference tags and its
file; the file's fields are the record's, so they stay beside it.)

Pure module. A homography of all reference-tag corners (not per-tag PnP, which flips for tags
parallel to the image plane) maps undistorted image pixels to arena metres on the plane of the
reference tags. Optional intrinsics (camera matrix and distortion coefficients) undistort the
corners first; the homography then absorbs the rest of the camera model.

The calibration file (YAML) holds one entry per camera::

    cameras:
      top:
        image_size: [1280, 720]
        image_to_arena: [[...], [...], [...]]
        reprojection_rms_mm: 0.21
        reprojection_max_mm: 0.48
        reference_ids: [500, 501, 502, 503]
        created: '2026-12-13T10:00:00+00:00'
        camera_matrix: [[...], [...], [...]]   # optional
        dist_coeffs: [k1, k2, p1, p2, k3]        # optional
        intrinsics_rms_px: 0.12                  # optional, from calibrate_intrinsics

``calibrate_intrinsics`` writes an entry with the intrinsics only (no ``image_to_arena``);
``calibrate`` then adds the homography, estimated with them.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, replace
import datetime
import math
import pathlib
from typing import Any

import cv2
import numpy as np
import numpy.typing as npt
from overhead_tracker.arena import Arena
from overhead_tracker.detection import Detections
from overhead_tracker.errors import ArenaError, CalibrationError
from swarm_msgs_py.yaml_file import read_yaml
import yaml

FloatArray = npt.NDArray[np.float64]


def apply_homography(matrix: npt.NDArray[Any], points: npt.ArrayLike) -> FloatArray:
    """Map points (N, 2) through a 3x3 homography; returns (N, 2)."""
    array = np.asarray(points, dtype=np.float64).reshape(-1, 2)
    mapped = array @ matrix[:, :2].T + matrix[:, 2]
    return np.asarray(mapped[:, :2] / mapped[:, 2:3], dtype=np.float64)


@dataclass(frozen=True)
class CameraCalibration:
    """One camera's mapping from image pixels to the arena floor.

    Attributes:
        camera: Camera name.
        image_size: (width, height) of the frames it was estimated on, px.
        image_to_arena: Homography from undistorted pixels to arena metres, 3x3.
        reprojection_rms_mm: RMS distance between mapped and known reference corners, mm.
        reprojection_max_mm: Largest such distance, mm.
        reference_ids: Reference tags used.
        created: ISO 8601 time of the estimate.
        camera_matrix: Optional intrinsics K, 3x3, px.
        dist_coeffs: Optional OpenCV distortion coefficients.

    """

    camera: str
    image_size: tuple[int, int]
    image_to_arena: FloatArray
    reprojection_rms_mm: float
    reprojection_max_mm: float
    reference_ids: tuple[int, ...]
    created: str
    camera_matrix: FloatArray | None = None
    dist_coeffs: FloatArray | None = None

    def undistort(self, pixels: FloatArray) -> FloatArray:
        """Undistort image points (N, 2), px; identity without intrinsics."""
        if self.camera_matrix is None or self.dist_coeffs is None:
            return np.asarray(pixels, dtype=np.float64).reshape(-1, 2)
        points = np.asarray(pixels, dtype=np.float64).reshape(-1, 1, 2)
        undistorted = cv2.undistortPoints(points, self.camera_matrix, self.dist_coeffs,
                                          P=self.camera_matrix)
        return np.asarray(undistorted.reshape(-1, 2), dtype=np.float64)

    def distort(self, pixels: FloatArray) -> FloatArray:
        """Map undistorted image points (N, 2), px, to the lens's pixels; identity without."""
        points = np.asarray(pixels, dtype=np.float64).reshape(-1, 2)
        if self.camera_matrix is None or self.dist_coeffs is None:
            return points
        rays = np.column_stack((points, np.ones(points.shape[0]))) @ np.linalg.inv(
            self.camera_matrix).T
        projected, _ = cv2.projectPoints(rays, np.zeros(3), np.zeros(3), self.camera_matrix,
                                         self.dist_coeffs)
        return np.asarray(projected.reshape(-1, 2), dtype=np.float64)

    def to_arena(self, pixels: FloatArray) -> FloatArray:
        """Map image points (N, 2), px, to arena points (N, 2), m."""
        return apply_homography(self.image_to_arena, self.undistort(pixels))

    def to_image(self, points: FloatArray) -> FloatArray:
        """Map arena points (N, 2), m, to undistorted image points (N, 2), px."""
        return apply_homography(np.linalg.inv(self.image_to_arena), points)

    def camera_centre(self) -> FloatArray | None:
        """Return the camera's optical centre (x, y, z), arena m (z up), or None.

        Known only with intrinsics: the floor-to-image homography is K [r1 r2 t] up to scale,
        so K^-1 of it gives the first two rotation columns and the translation; the centre is
        -R^T t, with the scale's sign that puts the camera above the floor.
        """
        if self.camera_matrix is None:
            return None
        columns = np.linalg.inv(self.camera_matrix) @ np.linalg.inv(self.image_to_arena)
        scale = 2.0 / (np.linalg.norm(columns[:, 0]) + np.linalg.norm(columns[:, 1]))
        first, second = columns[:, 0] * scale, columns[:, 1] * scale
        rotation = np.column_stack((first, second, np.cross(first, second)))
        u, _, vt = np.linalg.svd(rotation)  # nearest rotation: noise leaves it skewed
        rotation = u @ vt
        centre = -rotation.T @ (columns[:, 2] * scale)
        if centre[2] < 0:
            # The other sign of the scale flips t: same x, y, mirrored height.
            centre[2] = -centre[2]
        return np.asarray(centre, dtype=np.float64)


def estimate_calibration(camera: str, image_size: tuple[int, int],
                         corners_by_id: Mapping[int, FloatArray], arena: Arena,
                         min_reference_tags: int = 2,
                         camera_matrix: FloatArray | None = None,
                         dist_coeffs: FloatArray | None = None) -> CameraCalibration:
    """Estimate a camera's homography from the image corners of reference tags.

    Args:
        camera: Camera name.
        image_size: (width, height), px.
        corners_by_id: Image corners (4, 2) per reference tag id, detector order (averaged over
            several frames by the caller for a steadier estimate).
        arena: The arena with the reference tags' known poses.
        min_reference_tags: Fewest reference tags accepted.
        camera_matrix: Optional intrinsics for undistortion.
        dist_coeffs: Optional distortion coefficients.

    Raises:
        CalibrationError: Too few reference tags, or a degenerate (collinear) layout.

    """
    ids = sorted(i for i in corners_by_id if i in arena.reference_tags)
    if len(ids) < min_reference_tags:
        raise CalibrationError(
            f'camera {camera}: {len(ids)} reference tag(s) seen {ids}, need '
            f'{min_reference_tags} of {sorted(arena.reference_tags)}')
    draft = CameraCalibration(camera=camera, image_size=image_size, image_to_arena=np.eye(3),
                              reprojection_rms_mm=0.0, reprojection_max_mm=0.0,
                              reference_ids=tuple(ids), created='',
                              camera_matrix=camera_matrix, dist_coeffs=dist_coeffs)
    image = np.vstack([draft.undistort(np.asarray(corners_by_id[i], dtype=np.float64))
                       for i in ids])
    floor = np.vstack([arena.reference_tags[i].corners() for i in ids])
    # Spread of the points: a homography from nearly collinear points is meaningless.
    spread = np.linalg.svd(floor - floor.mean(axis=0), compute_uv=False)
    if spread[-1] < 1e-3 * spread[0] or spread[-1] < 1e-3:
        raise CalibrationError(f'camera {camera}: reference tags {ids} are (nearly) collinear')
    matrix, _ = cv2.findHomography(image, floor, method=0)
    if matrix is None or not np.isfinite(matrix).all():
        raise CalibrationError(f'camera {camera}: homography estimation failed for {ids}')
    errors = np.linalg.norm(apply_homography(matrix, image) - floor, axis=1) * 1000.0
    created = datetime.datetime.now(datetime.timezone.utc).isoformat(timespec='seconds')
    return replace(draft, image_to_arena=matrix / matrix[2, 2],
                   reprojection_rms_mm=float(np.sqrt(np.mean(errors ** 2))),
                   reprojection_max_mm=float(errors.max()), created=created)


class ReferenceAccumulator:
    """Average reference-tag corners over frames, for a steadier calibration."""

    def __init__(self, arena: Arena) -> None:
        self._arena = arena
        self._sums: dict[int, FloatArray] = {}
        self._counts: dict[int, int] = {}
        self.frames = 0

    def add(self, detections: Detections) -> None:
        """Add one frame's detections (non-reference tags are ignored)."""
        self.frames += 1
        for tag_id, corners in zip(detections.ids.tolist(), detections.corners):
            if tag_id in self._arena.reference_tags:
                self._sums[tag_id] = self._sums.get(tag_id, np.zeros((4, 2))) + corners
                self._counts[tag_id] = self._counts.get(tag_id, 0) + 1

    def mean_corners(self, min_fraction: float = 0.5) -> dict[int, FloatArray]:
        """Mean corners of the tags seen in at least ``min_fraction`` of the frames."""
        needed = max(1, math.ceil(min_fraction * self.frames))
        return {i: self._sums[i] / n for i, n in self._counts.items() if n >= needed}

    def clear(self) -> None:
        """Forget every frame."""
        self._sums.clear()
        self._counts.clear()
        self.frames = 0


def _matrix(value: Any, shape: tuple[int, ...], where: str) -> FloatArray:
    try:
        array = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError) as error:
        raise ArenaError(f'{where}: not a numeric array') from error
    if array.shape != shape or not np.isfinite(array).all():
        raise ArenaError(f'{where}: expected a finite array of shape {shape}, got {value!r}')
    return array


def calibration_to_dict(calibration: CameraCalibration) -> dict[str, Any]:
    """Plain YAML-ready dict of one calibration."""
    entry: dict[str, Any] = {
        'image_size': list(calibration.image_size),
        'image_to_arena': calibration.image_to_arena.tolist(),
        'reprojection_rms_mm': round(calibration.reprojection_rms_mm, 4),
        'reprojection_max_mm': round(calibration.reprojection_max_mm, 4),
        'reference_ids': list(calibration.reference_ids),
        'created': calibration.created,
    }
    if calibration.camera_matrix is not None and calibration.dist_coeffs is not None:
        entry['camera_matrix'] = calibration.camera_matrix.tolist()
        entry['dist_coeffs'] = calibration.dist_coeffs.ravel().tolist()
    return entry


def calibration_from_dict(camera: str, entry: Any, where: str) -> CameraCalibration:
    """Parse one camera's entry of a calibration file; raise ArenaError naming the problem."""
    if not isinstance(entry, dict):
        raise ArenaError(f'{where}: camera {camera} is not a mapping')
    size = _matrix(entry.get('image_size'), (2,), f'{where}: {camera}.image_size')
    matrix = _matrix(entry.get('image_to_arena'), (3, 3), f'{where}: {camera}.image_to_arena')
    if abs(np.linalg.det(matrix)) < 1e-15:
        raise ArenaError(f'{where}: {camera}.image_to_arena is singular')
    camera_matrix = dist = None
    if entry.get('camera_matrix') is not None:
        camera_matrix = _matrix(entry['camera_matrix'], (3, 3), f'{where}: {camera}.camera_matrix')
        coefficients = np.asarray(entry.get('dist_coeffs', []), dtype=np.float64).ravel()
        if coefficients.size not in (4, 5, 8, 12, 14):
            raise ArenaError(f'{where}: {camera}.dist_coeffs needs 4, 5, 8, 12 or 14 values')
        dist = coefficients
    return CameraCalibration(
        camera=camera, image_size=(int(size[0]), int(size[1])), image_to_arena=matrix,
        reprojection_rms_mm=float(entry.get('reprojection_rms_mm', math.nan)),
        reprojection_max_mm=float(entry.get('reprojection_max_mm', math.nan)),
        reference_ids=tuple(int(i) for i in entry.get('reference_ids', [])),
        created=str(entry.get('created', '')), camera_matrix=camera_matrix, dist_coeffs=dist)


def _camera_entries(file: pathlib.Path) -> dict[str, Any]:
    """Return the raw ``cameras`` mapping of a calibration file; ArenaError if malformed."""
    document = read_yaml(file, 'calibration file', ArenaError)
    cameras = document.get('cameras') if isinstance(document, dict) else None
    if not isinstance(cameras, dict) or not cameras:
        raise ArenaError(f'calibration file {file}: no "cameras" mapping')
    return {str(name): entry for name, entry in cameras.items()}


def load_calibrations(path: str | pathlib.Path) -> dict[str, CameraCalibration]:
    """Read a calibration file; raise ArenaError if it is missing or malformed.

    Entries with intrinsics only (written by ``calibrate_intrinsics``, no ``image_to_arena``
    yet) are left out: see ``load_intrinsics``.
    """
    file = pathlib.Path(path)
    return {name: calibration_from_dict(name, entry, str(file))
            for name, entry in _camera_entries(file).items()
            if not (isinstance(entry, dict) and 'image_to_arena' not in entry)}


def load_intrinsics(path: str | pathlib.Path,
                    camera: str) -> tuple[FloatArray, FloatArray] | None:
    """Return a camera's (camera_matrix, dist_coeffs) from a calibration file, or None."""
    file = pathlib.Path(path)
    entry = _camera_entries(file).get(camera)
    if not isinstance(entry, dict) or entry.get('camera_matrix') is None:
        return None
    where = str(file)
    matrix = _matrix(entry['camera_matrix'], (3, 3), f'{where}: {camera}.camera_matrix')
    try:
        coefficients = np.asarray(entry.get('dist_coeffs', []), dtype=np.float64).ravel()
    except (TypeError, ValueError) as error:
        raise ArenaError(f'{where}: {camera}.dist_coeffs: not a numeric array') from error
    if coefficients.size not in (4, 5, 8, 12, 14) or not np.isfinite(coefficients).all():
        raise ArenaError(f'{where}: {camera}.dist_coeffs needs 4, 5, 8, 12 or 14 values')
    return matrix, coefficients


def _write_entries(file: pathlib.Path, entries: dict[str, Any]) -> None:
    temporary = file.with_name(file.name + '.tmp')
    try:
        temporary.write_text(yaml.safe_dump({'cameras': entries}, sort_keys=True),
                             encoding='utf-8')
        temporary.replace(file)
    except OSError as error:
        raise ArenaError(f'cannot write calibration file {file}: {error.strerror}') from error


def save_intrinsics(path: str | pathlib.Path, camera: str, camera_matrix: FloatArray,
                    dist_coeffs: FloatArray, rms_px: float,
                    image_size: tuple[int, int]) -> bool:
    """Write a camera's intrinsics into the calibration file (other cameras kept).

    A homography already in that camera's entry was estimated with other (or no) intrinsics:
    it is removed (``calibrate`` makes a new one with these). Returns whether one was removed.

    Raises:
        ArenaError: The file exists but is malformed, or it cannot be written.

    """
    file = pathlib.Path(path)
    entries = _camera_entries(file) if file.exists() else {}
    previous = entries.get(camera)
    removed = isinstance(previous, dict) and 'image_to_arena' in previous
    entries[camera] = {
        'image_size': list(image_size), 'camera_matrix': np.asarray(camera_matrix).tolist(),
        'dist_coeffs': np.asarray(dist_coeffs).ravel().tolist(),
        'intrinsics_rms_px': round(float(rms_px), 4),
        'created': datetime.datetime.now(datetime.timezone.utc).isoformat(timespec='seconds')}
    _write_entries(file, entries)
    return removed


def save_calibrations(path: str | pathlib.Path,
                      calibrations: Sequence[CameraCalibration]) -> None:
    """Write calibrations, keeping other cameras already in the file (atomic replace).

    A camera's ``intrinsics_rms_px`` is kept when the new calibration uses the same intrinsics.

    Raises:
        ArenaError: The file exists but is malformed, or it cannot be written.

    """
    file = pathlib.Path(path)
    existing: dict[str, Any] = {}
    if file.exists():
        existing = _camera_entries(file)
        load_calibrations(file)  # refuse to rewrite a malformed file
    for calibration in calibrations:
        entry = calibration_to_dict(calibration)
        previous = existing.get(calibration.camera)
        if (isinstance(previous, dict) and 'intrinsics_rms_px' in previous
                and previous.get('camera_matrix') == entry.get('camera_matrix')):
            entry['intrinsics_rms_px'] = previous['intrinsics_rms_px']
        existing[calibration.camera] = entry
    _write_entries(file, existing)


class CalibrationStore:
    """A tracker's calibration file: read at start if it exists, rewritten after calibrations.

    Args:
        path: The file; empty: none (nothing is read or written).

    """

    def __init__(self, path: str | pathlib.Path) -> None:
        self.path = pathlib.Path(path) if str(path) else None

    @property
    def exists(self) -> bool:
        """Whether the file exists now."""
        return self.path is not None and self.path.exists()

    def load(self) -> dict[str, CameraCalibration]:
        """Return the file's calibrations; {} without a file or before it is first written.

        Raises:
            ArenaError: The file exists but cannot be read or is malformed.

        """
        return load_calibrations(self.path) if self.path is not None and self.exists else {}

    def intrinsics(self) -> dict[str, tuple[FloatArray, FloatArray]]:
        """Return the file's intrinsics per camera (those of ``calibrate_intrinsics`` too).

        Raises:
            ArenaError: The file exists but cannot be read or is malformed.

        """
        if self.path is None or not self.exists:
            return {}
        found = {name: load_intrinsics(self.path, name) for name in _camera_entries(self.path)}
        return {name: value for name, value in found.items() if value is not None}

    def save(self, calibrations: Sequence[CameraCalibration]) -> None:
        """Write ``calibrations`` into the file (other cameras kept); nothing without a file.

        Raises:
            ArenaError: The file cannot be written (the message names it).

        """
        if self.path is not None:
            save_calibrations(self.path, calibrations)
