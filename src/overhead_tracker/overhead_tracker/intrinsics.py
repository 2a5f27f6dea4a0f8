"""Lens calibration from a ChArUco board: camera matrix and distortion, with their error.

Pure module (OpenCV's ``cv2.aruco.CharucoBoard``, ``CharucoDetector`` and
``cv2.calibrateCamera``). Views of the board from several poses are collected
(``IntrinsicsAccumulator``), then calibrated; the result goes into the camera's entry of the
calibration file (``camera_matrix``, ``dist_coeffs``, ``intrinsics_rms_px``), where
``calibrate`` and the tracker read it.
"""

from __future__ import annotations

from dataclasses import dataclass
import math
from typing import Any

import cv2
import numpy as np
import numpy.typing as npt
from overhead_tracker.detection import dictionary_by_name
from overhead_tracker.errors import CalibrationError

FloatArray = npt.NDArray[np.float64]


@dataclass(frozen=True)
class BoardSpec:
    """A ChArUco board as printed.

    Attributes:
        squares: (columns, rows) of chessboard squares.
        square_m: Side of a square, m.
        marker_m: Side of a marker inside a white square, m.
        dictionary: Marker dictionary name (see detection.DICTIONARIES).

    """

    squares: tuple[int, int] = (9, 6)
    square_m: float = 0.03
    marker_m: float = 0.022
    dictionary: str = '4x4_50'

    def board(self) -> cv2.aruco.CharucoBoard:
        """Return OpenCV's board; CalibrationError for an impossible one."""
        if min(self.squares) < 2 or not 0 < self.marker_m < self.square_m:
            raise CalibrationError(f'ChArUco board: needs at least 2x2 squares and markers '
                                   f'smaller than the squares, got {self.squares}, square '
                                   f'{self.square_m} m, marker {self.marker_m} m')
        return cv2.aruco.CharucoBoard(self.squares, self.square_m, self.marker_m,
                                      dictionary_by_name(self.dictionary))


@dataclass(frozen=True)
class Intrinsics:
    """A camera's lens model.

    Attributes:
        camera_matrix: K, 3x3, px.
        dist_coeffs: OpenCV distortion coefficients (k1, k2, p1, p2, k3).
        rms_px: RMS reprojection error of the board corners, px.
        image_size: (width, height), px.
        views: Board views used.

    """

    camera_matrix: FloatArray
    dist_coeffs: FloatArray
    rms_px: float
    image_size: tuple[int, int]
    views: int


class IntrinsicsAccumulator:
    """Board corners of several views; ``calibrate`` estimates the lens from them."""

    def __init__(self, spec: BoardSpec, min_corners: int = 8) -> None:
        self.spec = spec
        self._board = spec.board()
        self._detector = cv2.aruco.CharucoDetector(self._board)
        self._min_corners = max(min_corners, 6)
        self._object: list[npt.NDArray[Any]] = []
        self._image: list[npt.NDArray[Any]] = []
        self.image_size: tuple[int, int] | None = None
        self.frames = 0

    @property
    def views(self) -> int:
        """Views kept (enough board corners seen)."""
        return len(self._object)

    def add(self, image: npt.NDArray[Any]) -> int:
        """Detect the board in one frame; return the corners kept (0: view not used)."""
        size = (int(image.shape[1]), int(image.shape[0]))
        if self.image_size is not None and size != self.image_size:
            raise CalibrationError(f'frame is {size[0]}x{size[1]}, earlier frames '
                                   f'{self.image_size[0]}x{self.image_size[1]}')
        self.image_size = size
        self.frames += 1
        corners, ids, _, _ = self._detector.detectBoard(image)
        if ids is None or len(ids) < self._min_corners:
            return 0
        # A ChArUco board matches its interpolated corners (one array), not marker quads.
        object_points, image_points = self._board.matchImagePoints(
            corners, ids)  # type: ignore[call-overload]
        if object_points is None or len(object_points) < self._min_corners:
            return 0
        self._object.append(np.asarray(object_points, dtype=np.float32).reshape(-1, 1, 3))
        self._image.append(np.asarray(image_points, dtype=np.float32).reshape(-1, 1, 2))
        return int(len(object_points))

    def calibrate(self, min_views: int = 5) -> Intrinsics:
        """Estimate K and (k1, k2, p1, p2, k3); CalibrationError with too few views."""
        if self.image_size is None or self.views < min_views:
            raise CalibrationError(f'ChArUco board seen (at least {self._min_corners} corners) '
                                   f'in {self.views} of {self.frames} frame(s), need '
                                   f'{min_views} views from different poses')
        rms, matrix, dist, _, _ = cv2.calibrateCamera(
            self._object, self._image, self.image_size, None, None)
        if not math.isfinite(rms) or not np.isfinite(matrix).all():
            raise CalibrationError('lens calibration failed (degenerate views)')
        return Intrinsics(camera_matrix=np.asarray(matrix, dtype=np.float64),
                          dist_coeffs=np.asarray(dist, dtype=np.float64).ravel(),
                          rms_px=float(rms), image_size=self.image_size, views=self.views)
