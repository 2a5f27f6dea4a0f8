"""Tag detection with OpenCV's aruco module, and sub-pixel corners from a tag-edge fit.

(Over 400 lines on purpose: the detector, its edge refiner, soft decoder and guided search
share the tag geometry, the cell sampling and the dictionary's codes.)

Pure module. Corners are image pixels with OpenCV's convention (pixel centres at integer
coordinates), in the detector's order: top-left, top-right, bottom-right, bottom-left of the
printed tag.

Corner refinement (``refine``):

* ``edge`` (default): the aruco corners (already refined with cornerSubPix) seed a fit of the
  four straight edges of the black square. Along each edge, intensity profiles across it are
  sampled; the edge crossing of each profile is the centroid of its rising gradient
  (unbiased for a symmetric blur); a robust line fit per edge and the
  intersections of adjacent lines give the corners. Tens of edge points per corner instead of a
  few pixels around it: about 4x less corner error than cornerSubPix on small tags.
* ``subpix``: OpenCV's CORNER_REFINE_SUBPIX only.
* ``none``: the raw contour corners.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
import functools
import math
from typing import Any

import cv2
import numpy as np
import numpy.typing as npt

from overhead_tracker.blur_fit import BlurredTagFitter
from overhead_tracker.errors import DetectionError, TrackerError

FloatArray = npt.NDArray[np.float64]

DICTIONARIES: dict[str, int] = {
    'apriltag_36h11': cv2.aruco.DICT_APRILTAG_36h11,
    'apriltag_36h10': cv2.aruco.DICT_APRILTAG_36h10,
    'apriltag_25h9': cv2.aruco.DICT_APRILTAG_25h9,
    'apriltag_16h5': cv2.aruco.DICT_APRILTAG_16h5,
    'aruco_original': cv2.aruco.DICT_ARUCO_ORIGINAL,
    'aruco_mip_36h12': cv2.aruco.DICT_ARUCO_MIP_36h12,
    **{f'{size}x{size}_{count}': getattr(cv2.aruco, f'DICT_{size}X{size}_{count}')
       for size in (4, 5, 6, 7) for count in (50, 100, 250, 1000)},
}

REFINEMENTS = ('edge', 'subpix', 'none')


def dictionary_by_name(name: str) -> cv2.aruco.Dictionary:
    """Return the predefined aruco dictionary ``name``; raise TrackerError listing the known."""
    code = DICTIONARIES.get(name.lower())
    if code is None:
        raise TrackerError(f'unknown tag dictionary "{name}"; known: {sorted(DICTIONARIES)}')
    return cv2.aruco.getPredefinedDictionary(code)


@dataclass(frozen=True)
class Detections:
    """Tags found in one frame.

    Attributes:
        ids: Tag ids, shape (N,).
        corners: Corners, shape (N, 4, 2), image px, detector order.

    """

    ids: npt.NDArray[np.int64]
    corners: FloatArray

    @property
    def count(self) -> int:
        """Return the number of tags."""
        return int(self.ids.shape[0])

    @classmethod
    def empty(cls) -> Detections:
        """No tags."""
        return cls(ids=np.zeros(0, dtype=np.int64), corners=np.zeros((0, 4, 2)))


def as_gray(frame: Any) -> npt.NDArray[np.uint8]:
    """Return an 8-bit grey view of a frame; raise DetectionError if it is not an image."""
    image: Any = frame
    if not isinstance(image, np.ndarray) or image.size == 0:
        raise DetectionError('frame is empty or not an array')
    if image.ndim == 3 and image.shape[2] == 3:
        image = cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
    elif image.ndim == 3 and image.shape[2] == 1:
        image = image[:, :, 0]
    elif image.ndim != 2:
        raise DetectionError(f'frame has shape {image.shape}; expected HxW or HxWx3')
    if image.dtype != np.uint8:
        if image.dtype == np.uint16:
            image = (image >> 8).astype(np.uint8)
        else:
            raise DetectionError(f'frame has dtype {image.dtype}; expected uint8 or uint16')
    return np.ascontiguousarray(image)


class EdgeRefiner:
    """Refine tag corners by fitting the four edges of the black square (see module doc).

    Args:
        samples_per_edge: Profiles across each edge.
        edge_margin: Fraction of the edge left out at each end (corners are rounded by blur).
        profile_cells: Half length of a profile, in tag cells (the border is one cell wide).
        max_profile_px: Upper bound on the half profile length, px.
        iterations: Re-centre the profiles on the fitted edges this many times.
        cells: Cells across the black square (the border included).
        min_contrast: Least grey-level step across an edge for its fit to be used.

    """

    def __init__(self, samples_per_edge: int = 16, edge_margin: float = 0.12,
                 profile_cells: float = 0.85, max_profile_px: float = 3.0,
                 iterations: int = 2, cells: int = 8, min_contrast: float = 15.0) -> None:
        self._samples = samples_per_edge
        self._margin = edge_margin
        self._profile_cells = profile_cells
        self._max_profile = max_profile_px
        self._iterations = iterations
        self._cells = cells
        self._min_contrast = min_contrast
        self._steps = 13

    def refine(self, gray: npt.NDArray[np.uint8], corners: FloatArray) -> FloatArray:
        """Return refined corners (N, 4, 2); tags whose fit fails keep their input corners."""
        refined = np.array(corners, dtype=np.float64, copy=True)
        if refined.shape[0] == 0:
            return refined
        for _ in range(self._iterations):
            refined = self._refine_once(gray, refined)
        return refined

    def _refine_once(self, gray: npt.NDArray[np.uint8], corners: FloatArray) -> FloatArray:
        n = corners.shape[0]
        start = corners
        end = np.roll(corners, -1, axis=1)
        along = end - start                                    # (N, 4, 2)
        length = np.linalg.norm(along, axis=2, keepdims=True)  # (N, 4, 1)
        direction = along / np.maximum(length, 1e-9)
        # Corners run clockwise in the image (v down): the outside is on the left of travel.
        outward = np.stack((direction[..., 1], -direction[..., 0]), axis=-1)
        cell = length.mean(axis=1, keepdims=True) / self._cells          # (N, 1, 1)
        half = np.minimum(self._profile_cells * cell, self._max_profile)  # (N, 1, 1)
        t = np.linspace(self._margin, 1.0 - self._margin, self._samples)
        offsets = np.linspace(-1.0, 1.0, self._steps)
        base = start[:, :, None, :] + t[None, None, :, None] * along[:, :, None, :]
        # (N, 4, K, M, 2): sample points, profile from inside (dark) to outside (light).
        points = (base[:, :, :, None, :] + offsets[None, None, None, :, None]
                  * half[..., None, None] * outward[:, :, None, None, :])
        map_x = points[..., 0].reshape(-1, self._steps).astype(np.float32)
        map_y = points[..., 1].reshape(-1, self._steps).astype(np.float32)
        profiles = cv2.remap(gray, map_x, map_y, interpolation=cv2.INTER_LINEAR,
                             borderMode=cv2.BORDER_REPLICATE).astype(np.float64)
        profiles = profiles.reshape(n, 4, self._samples, self._steps)
        gradient = np.diff(profiles, axis=-1)              # (N, 4, K, M-1)
        # Centroid of the rising part: exact for a symmetric blur whatever the sampling phase
        # (a parabola through the peak is biased on axis-aligned edges, where every profile
        # has the same phase); falling edges of data bits and of the quiet zone are clipped.
        rising = np.maximum(gradient, 0.0)
        weight = np.maximum(rising.sum(axis=-1), 1e-9)
        position = (rising * (np.arange(self._steps - 1) + 0.5)).sum(axis=-1) / weight
        crossing = (position / (self._steps - 1) * 2.0 - 1.0) * half[..., 0, None]
        # The step from the darkest pair of samples to the outer end: the inner end itself can
        # lie beyond the one-cell border, on white data cells, when the start is off the edge.
        pairs = 0.5 * (profiles[..., 1:] + profiles[..., :-1])
        contrast = profiles[..., -2:].mean(axis=-1) - pairs.min(axis=-1)
        contrast = np.median(contrast, axis=-1)[..., None, None]
        edge_points = base + crossing[..., None] * outward[:, :, None, :]
        good = (contrast[..., 0, 0] > self._min_contrast)
        lines = _fit_lines(edge_points)                         # (N, 4, 3): a, b, c
        result = corners.copy()
        for k in range(4):
            previous = lines[:, (k - 1) % 4]
            current = lines[:, k]
            point = np.cross(previous, current)
            ok = np.abs(point[:, 2]) > 1e-9
            intersection = point[:, :2] / np.where(ok, point[:, 2], 1.0)[:, None]
            moved = np.linalg.norm(intersection - corners[:, k], axis=1)
            use = ok & good[:, k] & good[:, (k - 1) % 4] & (moved < 1.5 * cell[:, 0, 0])
            result[use, k] = intersection[use]
        return result


class SoftDecoder:
    """Read a tag's id from blurred, noisy cell levels by matching every code (soft decoding).

    A hard threshold per cell misreads the bits of small blurred tags (a white cell between
    black ones stays below the midpoint). Instead, each code of the dictionary, in each of its
    four rotations, is blurred as the camera would (a Gaussian of ``blur_cells`` cell widths,
    several tried) with its border ring black and quiet zone white, and fitted to the levels
    measured at the cell centres (an offset and a contrast, least squares). The best code is
    accepted when its residual is clearly smaller than that of the best code of any other id
    (``ratio``) and its contrast is at least ``min_contrast`` grey levels.
    """

    def __init__(self, dictionary: cv2.aruco.Dictionary,
                 blur_cells: tuple[float, ...] = (0.2, 0.35, 0.5, 0.65),
                 motion_cells: tuple[float, ...] = (),
                 ratio: float = 0.45, min_contrast: float = 15.0,
                 shortlist: int = 48) -> None:
        size = dictionary.markerSize
        codes, ids, rotations = [], [], []
        for tag_id in range(dictionary.bytesList.shape[0]):
            bits = cv2.aruco.Dictionary.getBitsFromByteList(
                dictionary.bytesList[tag_id:tag_id + 1], size)
            for turn in range(4):
                # A code turned a quarter counter-clockwise ``turn`` times is what aruco's
                # identify() reports as rotation ``turn``.
                codes.append(np.rot90(bits, turn))
                ids.append(tag_id)
                rotations.append(turn)
        self._ids = np.asarray(ids, dtype=np.int64)
        self._rotations = np.asarray(rotations, dtype=np.int64)
        self._ratio = ratio
        self._min_contrast = min_contrast
        # Cells: 2 of floor, the quiet zone, the border, the data, and again (size + 8).
        total = size + 8
        grids = np.full((len(codes), total, total), 0.5)
        grids[:, 2:-2, 2:-2] = 1.0
        grids[:, 3:-3, 3:-3] = 0.0
        grids[:, 4:-4, 4:-4] = np.asarray(codes, dtype=np.float64)
        offsets = np.arange(-2, 3, dtype=np.float64)
        kernels = []
        for sigma in blur_cells:
            kernel = (np.array([_normal_cdf((d + 0.5) / sigma) for d in offsets])
                      - np.array([_normal_cdf((d - 0.5) / sigma) for d in offsets]))
            kernels.append((kernel, kernel))
        for length in motion_cells:
            # A box of ``length`` cells (motion blur along a tag axis) on top of the least blur.
            box = np.clip(length / 2.0 + 0.5 - np.abs(offsets), 0.0, 1.0)
            least = kernels[0][0]
            smeared = np.convolve(box, least, mode='same')
            kernels.extend([(smeared, least), (least, smeared)])
        templates = []
        for across, along in kernels:
            across, along = across / across.sum(), along / along.sum()
            rows = sum(across[k] * grids[:, k:k + total - 4, :] for k in range(5))
            blurred = sum(along[k] * rows[:, :, k:k + total - 4] for k in range(5))
            # The quiet zone, border and data cells: (C, (size + 4)^2).
            template = blurred.reshape(len(codes), -1)
            templates.append(template - template.mean(axis=1, keepdims=True))
        self._centred = np.stack(templates, axis=1)                 # (C, blurs, cells)
        self._energy = (self._centred ** 2).sum(axis=2)             # (C, blurs)
        self._bits = np.asarray(codes, dtype=np.float64).reshape(len(codes), -1)
        self._shortlist = min(shortlist, len(codes))

    def decode(self, levels: FloatArray, min_contrast: float | None = None
               ) -> tuple[int, int] | None:
        """Return (id, aruco rotation) of the cell levels (quiet zone to quiet zone), or None.

        ``min_contrast`` overrides the decoder's least contrast, grey levels.
        """
        least = self._min_contrast if min_contrast is None else min_contrast
        grid = np.asarray(levels, dtype=np.float64)
        observed = grid.reshape(-1) - grid.mean()
        # Only the codes nearest the hard-threshold bits (Hamming) are fitted: the true code
        # and its nearest rivals are among them, and the fit of all codes is 50 times slower.
        data = grid[2:-2, 2:-2].reshape(-1)
        bits = (data > (data.max() + data.min()) / 2.0).astype(np.float64)
        hamming = self._bits @ (1.0 - bits) + (1.0 - self._bits) @ bits
        near = np.argpartition(hamming, self._shortlist - 1)[:self._shortlist]
        centred, energy = self._centred[near], self._energy[near]
        projection = centred @ observed                              # (K, blurs)
        contrast = projection / energy
        residual = float((observed ** 2).sum()) - contrast * projection
        residual[contrast <= 0] = np.inf
        blur = residual.argmin(axis=1)
        best_residual = residual[np.arange(near.shape[0]), blur]
        best_contrast = contrast[np.arange(near.shape[0]), blur]
        ids = self._ids[near]
        order = np.argsort(best_residual)
        first = int(order[0])
        others = order[ids[order] != ids[first]]
        if not others.size or best_contrast[first] < least:
            return None
        if best_residual[first] > self._ratio * best_residual[int(others[0])]:
            return None
        return int(ids[first]), int(self._rotations[near[first]])


@functools.lru_cache(maxsize=None)
def _soft_decoder(dictionary: str, motion_cells: tuple[float, ...]) -> SoftDecoder:
    """One soft decoder per dictionary for the process (its templates take a moment)."""
    return SoftDecoder(dictionary_by_name(dictionary), motion_cells=motion_cells)


@functools.lru_cache(maxsize=None)
def _blur_fitter(dictionary: str) -> BlurredTagFitter:
    """One blurred-tag fitter per dictionary for the process."""
    return BlurredTagFitter(dictionary_by_name(dictionary))


def _normal_cdf(value: float) -> float:
    return 0.5 * (1.0 + math.erf(value / math.sqrt(2.0)))


def _deduplicate(ids: npt.NDArray[np.int64],
                 corners: FloatArray) -> tuple[npt.NDArray[np.int64], FloatArray]:
    """Drop repeats of a tag at the same place (aruco can report the outer and inner contour).

    Two tags with the same id at different places are both kept: that is a wrong setup the
    caller must see, not something to hide here.
    """
    keep: list[int] = []
    centres = corners.mean(axis=1)
    sizes = np.linalg.norm(corners[:, 0] - corners[:, 2], axis=1)
    for index in range(ids.shape[0]):
        if not any(ids[k] == ids[index]
                   and np.linalg.norm(centres[k] - centres[index]) < 0.5 * sizes[k]
                   for k in keep):
            keep.append(index)
    return ids[keep], corners[keep]


def _fit_lines(points: FloatArray) -> FloatArray:
    """Fit a line a*u + b*v + c = 0 (a^2 + b^2 = 1) to each (..., K, 2) point set.

    Total least squares, then one pass without points beyond 3 robust sigmas (occlusion).
    """
    def tls(pts: FloatArray, weights: FloatArray) -> FloatArray:
        total = weights.sum(axis=-1, keepdims=True)
        mean = (pts * weights[..., None]).sum(axis=-2) / total
        du = pts[..., 0] - mean[..., None, 0]
        dv = pts[..., 1] - mean[..., None, 1]
        suu = (weights * du * du).sum(axis=-1)
        svv = (weights * dv * dv).sum(axis=-1)
        suv = (weights * du * dv).sum(axis=-1)
        # Principal direction of the 2x2 scatter in closed form; the normal is across it.
        angle = 0.5 * np.arctan2(2.0 * suv, suu - svv)
        normal = np.stack((-np.sin(angle), np.cos(angle)), axis=-1)
        c = -(normal * mean).sum(axis=-1)
        return np.concatenate((normal, c[..., None]), axis=-1)

    weights = np.ones(points.shape[:-1])
    line = tls(points, weights)
    residual = np.abs((points * line[..., None, :2]).sum(axis=-1) + line[..., None, 2])
    sigma = 1.4826 * np.median(residual, axis=-1, keepdims=True) + 0.02
    weights = (residual < 3.0 * sigma).astype(np.float64)
    weights[weights.sum(axis=-1) < 4] = 1.0
    return tls(points, weights)


class TagDetector:
    """Find tags of one dictionary in grey frames, with sub-pixel corners.

    Args:
        dictionary: Dictionary name (see DICTIONARIES), AprilTag 36h11 by default.
        refine: Corner refinement, one of REFINEMENTS.
        min_perimeter_px: Smallest tag perimeter searched, px (small tags are the norm
            overhead: 40 mm at 2 mm/px is 20 px a side).
        threshold_windows: Adaptive threshold window sizes, odd px >= 3 (one pass each: a
            single window 5 is faster and finds a few tags fewer in poor light).

    """

    def __init__(self, dictionary: str = 'apriltag_36h11', refine: str = 'edge',
                 min_perimeter_px: float = 40.0,
                 threshold_windows: tuple[int, ...] = (5, 15)) -> None:
        if refine not in REFINEMENTS:
            raise TrackerError(f'unknown corner refinement "{refine}"; use one of {REFINEMENTS}')
        windows = sorted(set(threshold_windows))
        if not windows or any(w < 3 or w % 2 == 0 for w in windows) or (
                len(windows) > 2 and len({b - a for a, b in zip(windows, windows[1:])}) > 1):
            raise TrackerError(f'threshold_windows must be odd sizes >= 3, evenly spaced, got '
                               f'{list(threshold_windows)}')
        self.dictionary_name = dictionary
        self._dictionary = dictionary_by_name(dictionary)
        self._min_perimeter = min_perimeter_px
        self._refine = refine
        self._parameters = cv2.aruco.DetectorParameters()
        # The edge fit starts from the contour corners: cornerSubPix with a window small enough
        # for 2 px cells can lock onto a data-bit corner of an axis-aligned tag.
        self._parameters.cornerRefinementMethod = (
            cv2.aruco.CORNER_REFINE_SUBPIX if refine == 'subpix' else cv2.aruco.CORNER_REFINE_NONE)
        self._parameters.cornerRefinementWinSize = 2
        # Tuned on 20 px tags (40 mm at 2 mm/px): small threshold windows, bits read from 8x8
        # samples per cell away from the cell edges, closely packed tags allowed.
        self._parameters.adaptiveThreshWinSizeMin = windows[0]
        self._parameters.adaptiveThreshWinSizeMax = windows[-1]
        self._parameters.adaptiveThreshWinSizeStep = (windows[1] - windows[0]
                                                      if len(windows) > 1 else 10)
        self._parameters.perspectiveRemovePixelPerCell = 8
        self._parameters.perspectiveRemoveIgnoredMarginPerCell = 0.3
        self._parameters.errorCorrectionRate = 1.0
        self._parameters.minMarkerDistanceRate = 0.02
        self._parameters.minCornerDistanceRate = 0.01
        self._detectors: dict[int, cv2.aruco.ArucoDetector] = {}
        self._edges = EdgeRefiner(cells=self._dictionary.markerSize + 2)
        self._soft = _soft_decoder(dictionary.lower(), (1.0, 2.0, 3.0))
        self._faint_edges = EdgeRefiner(cells=self._dictionary.markerSize + 2, min_contrast=8.0)
        self._blur_fit = _blur_fitter(dictionary.lower())

    def _detector_for(self, longest_side: int) -> cv2.aruco.ArucoDetector:
        detector = self._detectors.get(longest_side)
        if detector is None:
            parameters = self._parameters
            parameters.minMarkerPerimeterRate = min(self._min_perimeter / longest_side, 4.0)
            detector = cv2.aruco.ArucoDetector(self._dictionary, parameters)
            self._detectors[longest_side] = detector
        return detector

    def detect(self, frame: Any) -> Detections:
        """Detect every tag in a frame (grey or BGR, uint8); raise DetectionError if bad."""
        gray = as_gray(frame)
        detector = self._detector_for(max(gray.shape))
        corners, ids, rejected = detector.detectMarkers(gray)
        found_ids = np.zeros(0, dtype=np.int64)
        found = np.zeros((0, 4, 2))
        if ids is not None and len(corners) > 0:
            found_ids = np.asarray(ids, dtype=np.int64).reshape(-1)
            found = np.stack([np.asarray(c, dtype=np.float64).reshape(4, 2) for c in corners])
        if self._refine != 'edge':
            return Detections(*_deduplicate(found_ids, found))
        candidates = np.zeros((0, 4, 2))
        if rejected is not None and len(rejected) > 0:
            candidates = self._rescue_candidates(np.stack(
                [np.asarray(c, dtype=np.float64).reshape(4, 2) for c in rejected]), found)
        # One edge fit for the accepted tags and the candidates to decode again.
        refined = self._edges.refine(gray, np.concatenate((found, candidates)))
        found_ids, found = _deduplicate(found_ids, refined[:found.shape[0]])
        if candidates.shape[0]:
            rescued_ids, rescued = self._rescue(gray, refined[found.shape[0]:], found)
            found_ids = np.concatenate((found_ids, rescued_ids))
            found = np.concatenate((found, rescued))
        return Detections(ids=found_ids, corners=found)

    def _rescue_candidates(self, candidates: FloatArray, accepted: FloatArray) -> FloatArray:
        """Rejected quads worth decoding again: tag-sized, square-ish, away from found tags."""
        # The edge fit needs the detector's clockwise (in the image) order; candidates may
        # come either way round.
        shifted = np.roll(candidates, -1, axis=1)
        area = (candidates[..., 0] * shifted[..., 1] - shifted[..., 0] * candidates[..., 1])
        counter = area.sum(axis=1) < 0
        candidates = candidates.copy()
        candidates[counter] = candidates[counter][:, ::-1]
        side = np.linalg.norm(candidates - np.roll(candidates, -1, axis=1), axis=2)
        plausible = (side.min(axis=1) > 0.5 * side.max(axis=1)) & (
            side.sum(axis=1) >= self._min_perimeter)
        if accepted.shape[0]:
            # Most rejected quads are contours inside or around tags already found.
            centres = candidates.mean(axis=1)
            reach = 0.75 * np.linalg.norm(accepted[:, 0] - accepted[:, 2], axis=1)
            apart = np.linalg.norm(centres[:, None, :] - accepted.mean(axis=1)[None, :, :],
                                   axis=2)
            plausible &= ~(apart < reach[None, :]).any(axis=1)
        return candidates[plausible]

    def _rescue(self, gray: npt.NDArray[np.uint8], candidates: FloatArray,
                accepted: FloatArray) -> tuple[npt.NDArray[np.int64], FloatArray]:
        """Decode rejected quads again from their edge-fitted corners.

        aruco reads the bits of a small tag from its raw contour corners; half a pixel off on a
        2-pixel cell misreads bits. Re-reading the candidates it rejected from refined corners
        (``_read``) recovers most of those tags; the dictionary's Hamming distance guards the
        ids.
        """
        centres = accepted.mean(axis=1)
        ids: list[int] = []
        quads: list[FloatArray] = []
        for quad in candidates:
            centre = quad.mean(axis=0)
            if centres.size and (np.linalg.norm(centres - centre, axis=1)
                                 < 0.5 * np.linalg.norm(quad[0] - quad[2])).any():
                continue
            decoded = self._read(gray, quad, 20.0)
            if decoded is None:
                continue
            ids.append(decoded[0])
            quads.append(np.roll(quad, decoded[1], axis=0))
            centres = np.vstack((centres.reshape(-1, 2), centre))
        if not ids:
            return np.zeros(0, dtype=np.int64), np.zeros((0, 4, 2))
        return np.asarray(ids, dtype=np.int64), np.stack(quads)

    def _read(self, gray: npt.NDArray[np.uint8], quad: FloatArray,
              min_contrast: float) -> tuple[int, int] | None:
        """Return (id, rotation) of the tag in a quad (clockwise corners), or None.

        The cell levels (3x3 samples per cell, from a ring of quiet zone in) are read with a
        threshold halfway between the border and the quiet zone and identified with aruco's
        error correction; failing that, soft-decoded (``SoftDecoder``: blur-tolerant).
        """
        cells = self._dictionary.markerSize + 2
        matrix = cv2.getPerspectiveTransform(_UNIT_SQUARE, quad.astype(np.float32))
        points = _cell_samples(cells) @ matrix[:, :2].T + matrix[:, 2]
        points = (points[:, :2] / points[:, 2:3]).astype(np.float32)
        samples = cv2.remap(gray, points[:, 0].reshape(1, -1), points[:, 1].reshape(1, -1),
                            interpolation=cv2.INTER_LINEAR,
                            borderMode=cv2.BORDER_REPLICATE).astype(np.float64)
        n = cells + 2
        levels = samples.reshape(n, 3, n, 3).mean(axis=(1, 3))
        quiet = np.concatenate((levels[0], levels[-1], levels[1:-1, 0], levels[1:-1, -1]))
        ring = levels[1:-1, 1:-1]
        border = np.concatenate((ring[0], ring[-1], ring[1:-1, 0], ring[1:-1, -1]))
        dark, light = float(np.median(border)), float(np.median(quiet))
        if light - dark < min_contrast:
            return None
        threshold = (dark + light) / 2.0
        if (border > threshold).sum() <= 2:
            bits = (ring[1:-1, 1:-1] > threshold).astype(np.uint8)
            ok, tag_id, rotation = self._dictionary.identify(bits, 0.6)
            if ok:
                return int(tag_id), int(rotation)
        return self._soft.decode(levels, min_contrast)

    def detect_guided(self, frame: Any, predicted: Mapping[int, FloatArray],
                      found: Detections,
                      motion: Mapping[int, FloatArray] | None = None) -> Detections:
        """Look for tags where they are expected and the full-frame detection missed them.

        ``predicted`` maps tag ids to their expected image corners (4, 2), detector order
        (from the tracks). Each expected tag not in ``found`` is edge-fitted from its predicted
        corners (accepting half the contrast the full-frame search needs: a faint tag) and
        read as in ``_read``; failing that (a motion-blurred tag: no edges left), a model of
        the smeared tag is fitted to the pixels (``BlurredTagFitter``), its smear started
        along ``motion`` (the tag's image velocity, px/s, by id; none: along the tag's x
        axis). A tag is accepted only with the expected id, and not where a found tag
        already is. Returns the tags added (their corners in detector order).
        """
        gray = as_gray(frame)
        height, width = gray.shape
        known = set(found.ids.tolist())
        centres = found.corners.mean(axis=1) if found.count else np.zeros((0, 2))
        ids: list[int] = []
        quads: list[FloatArray] = []
        for tag_id, corners in predicted.items():
            quad = np.asarray(corners, dtype=np.float64).reshape(4, 2)
            centre = quad.mean(axis=0)
            side = float(np.linalg.norm(quad[0] - quad[1]))
            if tag_id in known or not (side > 0.0 and 0.0 <= centre[0] < width
                                       and 0.0 <= centre[1] < height):
                continue
            if centres.size and (np.linalg.norm(centres - centre, axis=1) < side).any():
                continue
            refined = self._faint_edges.refine(gray, quad[None])[0]
            decoded = self._read(gray, refined, 10.0)
            if decoded is not None and decoded[0] == tag_id:
                ids.append(tag_id)
                quads.append(np.roll(refined, decoded[1], axis=0))
                continue
            velocity = None if motion is None else motion.get(tag_id)
            direction = quad[1] - quad[0] if velocity is None else np.asarray(velocity)
            norm = float(np.linalg.norm(direction))
            smear = 0.3 * side * direction / norm if norm > 1e-9 else np.zeros(2)
            fitted = self._blur_fit.fit(gray, quad, tag_id, smear)
            if fitted is not None:
                ids.append(tag_id)
                quads.append(fitted.corners)
        if not ids:
            return Detections.empty()
        return Detections(ids=np.asarray(ids, dtype=np.int64), corners=np.stack(quads))

    def detect_blobs(self, frame: Any, side_px: float, wanted: set[int],
                     found: Detections) -> Detections:
        """Find tags of ``wanted`` ids that no contour shows, as dark square blobs.

        Blur (motion blur above all) breaks the thin black border into pieces, and aruco then
        finds no quad at all. The whole tag is still a dark square on its white quiet zone: a
        threshold against the local mean over twice the tag side (``side_px``, from the tags
        found), closed to fill the white bits, gives one blob per tag; its rotated bounding
        box seeds the edge fit, then the tag is read as in ``_read``. Only ids in ``wanted``
        are kept, and not where a found tag already is.
        """
        gray = as_gray(frame)
        window = int(2 * side_px) | 1
        mean = cv2.blur(gray, (window, window))
        below = (gray.astype(np.int16) < mean.astype(np.int16) - 20).astype(np.uint8)
        close = max(int(round(side_px / 3.0)), 1)
        dark = cv2.morphologyEx(below, cv2.MORPH_CLOSE,
                                cv2.getStructuringElement(cv2.MORPH_RECT, (close, close)))
        count, labels, stats, _ = cv2.connectedComponentsWithStats(dark, connectivity=8)
        area = stats[1:, cv2.CC_STAT_AREA]
        extent = np.maximum(stats[1:, cv2.CC_STAT_WIDTH], stats[1:, cv2.CC_STAT_HEIGHT])
        plausible = 1 + np.flatnonzero((area > 0.5 * side_px ** 2) & (area < 1.8 * side_px ** 2)
                                       & (extent < 1.8 * side_px))
        centres = found.corners.mean(axis=1) if found.count else np.zeros((0, 2))
        ids: list[int] = []
        quads: list[FloatArray] = []
        for label in plausible.tolist():
            x, y, w, h = stats[label, :4]
            mask = labels[y:y + h, x:x + w] == label
            vv, uu = np.nonzero(mask)
            points = np.column_stack((uu + x, vv + y)).astype(np.float32)
            box = cv2.boxPoints(cv2.minAreaRect(points)).astype(np.float64)
            centre = box.mean(axis=0)
            if centres.size and (np.linalg.norm(centres - centre, axis=1) < side_px).any():
                continue
            shifted = np.roll(box, -1, axis=0)
            if (box[:, 0] * shifted[:, 1] - shifted[:, 0] * box[:, 1]).sum() < 0:
                box = box[::-1].copy()
            refined = self._faint_edges.refine(gray, box[None])[0]
            decoded = self._read(gray, refined, 20.0)
            if decoded is None or decoded[0] not in wanted or decoded[0] in ids:
                continue
            ids.append(decoded[0])
            quads.append(np.roll(refined, decoded[1], axis=0))
            centres = np.vstack((centres.reshape(-1, 2), centre))
        if not ids:
            return Detections.empty()
        return Detections(ids=np.asarray(ids, dtype=np.int64), corners=np.stack(quads))


_UNIT_SQUARE = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]], dtype=np.float32)


@functools.lru_cache(maxsize=None)
def _cell_samples(cells: int) -> FloatArray:
    """Sample points of a tag's cells, a ring of quiet zone included, 3x3 per cell (unit)."""
    grid = np.arange(-1, cells + 1, dtype=np.float64)
    coords = (grid[:, None] + np.array([0.3, 0.5, 0.7])[None, :]).reshape(-1)
    uu, vv = np.meshgrid(coords, coords)
    return np.asarray(np.stack((uu.ravel(), vv.ravel()), axis=1) / cells, dtype=np.float64)
