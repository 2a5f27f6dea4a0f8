"""Fit a motion-blurred tag model to the image: pose, smear and id of a fast robot's tag.

Pure module. A robot moving during the exposure smears its tag along its path: at 8 px of
smear on 3 px cells the border and the bits are gone as edges, and neither aruco's contours nor
an edge fit find the tag. The tag is still all there as a blurred pattern, and a model of it is
fitted to the pixels (``BlurredTagFitter.fit``): the tag's square (its corners moved by a
similarity from a start), a box smear of vector ``b`` px (the image moves by ``b`` over the
exposure; the corners found are those of mid-exposure) on top of a Gaussian optical blur, and
three grey levels (black, white, the floor around the quiet zone) solved linearly at each step,
with the code of the id expected (a track's, or the soft decoder's reading of a blob). At the
end the codes nearest the cells' own levels, in each rotation, are fitted with the geometry
found, and the tag is accepted only when the expected code is clearly the best (``ratio``), as
the soft decoder does.
"""

from __future__ import annotations

from dataclasses import dataclass
import math

import cv2
import numpy as np
import numpy.typing as npt

FloatArray = npt.NDArray[np.float64]

_UNIT_SQUARE = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]], dtype=np.float32)
# Finite-difference steps of the parameters: shift (px), turn (rad), log scale, smear (px).
_STEPS = np.array([0.05, 0.05, 0.004, 0.004, 0.1, 0.1])


@dataclass(frozen=True)
class FittedTag:
    """A tag found by the model fit.

    Attributes:
        tag_id: Its id.
        corners: Mid-exposure corners (4, 2), detector order.
        smear_px: Image motion over the exposure (2,), px.
        fit: Share of the patch's grey-level variance the model explains (R^2).

    """

    tag_id: int
    corners: FloatArray
    smear_px: FloatArray
    fit: float


class BlurredTagFitter:
    """Fit blurred tag models (see the module docstring).

    Args:
        dictionary: The tags' dictionary.
        blur_px: Optical blur (Gaussian sigma) of the model, px.
        iterations: Gauss-Newton steps at most.
        ratio: The best code's residual must be below this share of the best other id's.
        min_fit: Least R^2 of the fit.
        min_contrast: Least white-black step of the fit, grey levels.
        texels_per_cell: Raster resolution of the model.

    """

    def __init__(self, dictionary: cv2.aruco.Dictionary, blur_px: float = 1.0,
                 iterations: int = 12, ratio: float = 0.6, min_fit: float = 0.6,
                 min_contrast: float = 15.0, texels_per_cell: int = 6) -> None:
        size = dictionary.markerSize
        self._size = size
        self._cells = size + 2
        self._texels = texels_per_cell
        self._blur = blur_px
        self._iterations = iterations
        self._ratio = ratio
        self._min_fit = min_fit
        self._min_contrast = min_contrast
        self._shortlist = 48
        codes, ids = [], []
        for tag_id in range(dictionary.bytesList.shape[0]):
            bits = cv2.aruco.Dictionary.getBitsFromByteList(
                dictionary.bytesList[tag_id:tag_id + 1], size)
            for turn in range(4):
                codes.append(np.rot90(bits, turn).reshape(-1))
                ids.append(tag_id)
        self._codes = np.asarray(codes, dtype=np.float64)        # (C, size^2), rotation 0 first
        self._code_ids = np.asarray(ids, dtype=np.int64)
        # Rasters of the model, cells + 4 wide (a ring of quiet zone and a ring of floor).
        width = (self._cells + 4) * texels_per_cell
        cell = np.arange(width) // texels_per_cell - 2          # cell index, -2 .. cells + 1
        row, col = np.meshgrid(cell, cell, indexing='ij')
        inside = (row >= 0) & (row < self._cells) & (col >= 0) & (col < self._cells)
        quiet = (row >= -1) & (row <= self._cells) & (col >= -1) & (col <= self._cells)
        self._quiet = (quiet & ~inside).astype(np.float32)
        self._floor = (~quiet).astype(np.float32)
        data = [((row == r + 1) & (col == c + 1)).astype(np.float32)
                for r in range(size) for c in range(size)]
        self._data = np.stack(data)                              # (size^2, W, W)

    def fit(self, gray: npt.NDArray[np.uint8], corners: FloatArray, tag_id: int,
            smear_px: FloatArray) -> FittedTag | None:
        """Fit tag ``tag_id`` started at ``corners`` (4, 2, detector order).

        ``smear_px`` starts the smear vector. Returns None when the fit fails or its code is
        not clearly ``tag_id``'s.
        """
        start = np.asarray(corners, dtype=np.float64).reshape(4, 2)
        side = float(np.mean(np.linalg.norm(start - np.roll(start, -1, axis=0), axis=1)))
        if not side > 4.0:
            return None
        cell_px = side / self._cells
        sigma = self._blur / cell_px * self._texels
        bits = self._codes[4 * tag_id].reshape(-1, 1, 1)
        rasters = [self._quiet, self._floor,
                   (self._data * bits).sum(axis=0, dtype=np.float32)]
        blurred = np.stack([cv2.GaussianBlur(r, (0, 0), sigma) for r in rasters])
        reach = 1.5 * cell_px + 0.5 * float(np.linalg.norm(smear_px)) + 2.0
        low = np.floor(start.min(axis=0) - reach).astype(int)
        high = np.ceil(start.max(axis=0) + reach).astype(int)
        low = np.maximum(low, 0)
        high = np.minimum(high, np.array(gray.shape[::-1]) - 1)
        if np.any(high - low < 4):
            return None
        uu, vv = np.meshgrid(np.arange(low[0], high[0] + 1), np.arange(low[1], high[1] + 1))
        pixels = np.column_stack((uu.ravel(), vv.ravel())).astype(np.float64)
        observed = gray[low[1]:high[1] + 1, low[0]:high[0] + 1].astype(np.float64).ravel()
        centre = start.mean(axis=0)
        samples = max(3, int(math.ceil(float(np.linalg.norm(smear_px)) * 1.0)) + 2)

        def model(params: FloatArray) -> tuple[FloatArray, FloatArray]:
            """Return the linear model's columns at these parameters, and the corners."""
            quad = self._moved(start, centre, params)
            steps = max(samples, int(math.ceil(math.hypot(params[4], params[5]) * 1.0)) + 2)
            columns = self._render(blurred, quad, pixels, params[4:6], steps)
            return columns, quad

        def residual(params: FloatArray) -> FloatArray:
            columns, _ = model(params)
            design = self._design(columns)
            return np.asarray(observed - design @ _least_squares(design, observed),
                              dtype=np.float64)

        params = np.array([0.0, 0.0, 0.0, 0.0, float(smear_px[0]), float(smear_px[1])])
        current = residual(params)
        damping = 1e-3
        for _ in range(self._iterations):
            jacobian = np.column_stack([
                (residual(params + step * np.eye(6)[k]) - current) / step
                for k, step in enumerate(_STEPS)])
            normal = jacobian.T @ jacobian
            gradient = jacobian.T @ current
            improved = False
            for _ in range(4):
                delta = np.linalg.solve(normal + damping * np.diag(np.diag(normal) + 1e-9),
                                        -gradient)
                trial = params + delta
                trial_residual = residual(trial)
                if (trial_residual ** 2).sum() < (current ** 2).sum():
                    params, current = trial, trial_residual
                    damping = max(damping / 3.0, 1e-6)
                    improved = True
                    break
                damping *= 10.0
            if not improved or np.all(np.abs(delta) < 0.2 * _STEPS):
                break
        columns, quad = model(params)
        if float(np.linalg.norm(quad.mean(axis=0) - centre)) > 0.5 * side:
            return None
        smear = params[4:6]
        # Every cell's column, for the fit of every code with the geometry found.
        cell_rasters = np.stack([cv2.GaussianBlur(r, (0, 0), sigma) for r in self._data])
        steps = max(samples, int(math.ceil(float(np.linalg.norm(smear)) * 1.0)) + 2)
        cells = self._render(cell_rasters, quad, pixels, smear, steps, floor_first=False)
        return self._best_code(observed, columns[:, 0], columns[:, 1], cells, quad, smear,
                               tag_id)

    def _moved(self, start: FloatArray, centre: FloatArray, params: FloatArray) -> FloatArray:
        """Return the start corners shifted, turned and scaled about their centre."""
        cos_a, sin_a = math.cos(params[2]), math.sin(params[2])
        rotation = math.exp(params[3]) * np.array([[cos_a, -sin_a], [sin_a, cos_a]])
        return np.asarray(centre + params[:2] + (start - centre) @ rotation.T,
                          dtype=np.float64)

    def _render(self, blurred: npt.NDArray[np.float32], quad: FloatArray, pixels: FloatArray,
                smear: FloatArray, steps: int, floor_first: bool = True) -> FloatArray:
        """Return each raster seen at the pixels through the tag's pose, over the smear."""
        to_unit = cv2.getPerspectiveTransform(quad.astype(np.float32), _UNIT_SQUARE)
        # Straight to raster pixels: the unit square scaled and shifted by the quiet zone and
        # floor rings.
        scale = self._cells * self._texels
        to_raster = np.array([[scale, 0.0, 2.0 * self._texels - 0.5],
                              [0.0, scale, 2.0 * self._texels - 0.5],
                              [0.0, 0.0, 1.0]]) @ to_unit
        offsets = np.linspace(-0.5, 0.5, steps)
        points = (pixels[None, :, :] - offsets[:, None, None] * smear[None, None, :])
        raster = cv2.perspectiveTransform(points.reshape(-1, 1, 2).astype(np.float32),
                                          to_raster).reshape(-1, 2)
        # One row per smear step (remap's maps must stay below 32767 px a side).
        map_x = np.ascontiguousarray(raster[:, 0].reshape(steps, -1))
        map_y = np.ascontiguousarray(raster[:, 1].reshape(steps, -1))
        columns = []
        for first in range(0, blurred.shape[0], 4):
            group = blurred[first:first + 4]
            image = cv2.merge(list(group)) if group.shape[0] > 1 else group[0]
            # Beyond the rasters: floor (channel 1 of the first group), nothing else.
            border = (0.0, 1.0, 0.0, 0.0) if first == 0 and floor_first else (0.0,) * 4
            sampled = cv2.remap(image, map_x, map_y, interpolation=cv2.INTER_LINEAR,
                                borderMode=cv2.BORDER_CONSTANT, borderValue=border)
            sampled = sampled.reshape(steps, pixels.shape[0], -1)
            columns.append(sampled.mean(axis=0))
        return np.asarray(np.concatenate(columns, axis=1), dtype=np.float64)

    @staticmethod
    def _design(columns: FloatArray) -> FloatArray:
        """Return the linear model's design: black level, white (quiet zone, bits), floor."""
        white = columns[:, 0:1] + columns[:, 2:3]
        return np.concatenate((np.ones((columns.shape[0], 1)), white, columns[:, 1:2]), axis=1)

    def _best_code(self, observed: FloatArray, quiet: FloatArray, floor: FloatArray,
                   cells: FloatArray, quad: FloatArray, smear: FloatArray,
                   expected: int) -> FittedTag | None:
        """Fit the nearest codes (3 levels each); return the tag if clearly the expected id's."""
        n = observed.shape[0]
        # Only the codes nearest the cells' own levels (free fit, thresholded) are fitted, and
        # the expected one: the true code and its nearest rivals are among them.
        free = np.column_stack((np.ones(n), quiet, floor, cells))
        levels = _least_squares(free, observed)[3:]
        bits = (levels > 0.5 * levels.max()).astype(np.float64)
        hamming = self._codes @ (1.0 - bits) + (1.0 - self._codes) @ bits
        near = np.argpartition(hamming, self._shortlist - 1)[:self._shortlist]
        near = np.union1d(near, 4 * expected + np.arange(4))
        codes, code_ids = self._codes[near], self._code_ids[near]
        white = quiet[:, None] + cells @ codes.T                  # (n, C)
        # Normal equations of [1, white_c, floor] for every code c at once.
        s_ww = (white * white).sum(axis=0)
        s_w1 = white.sum(axis=0)
        s_wf = floor @ white
        s_wy = observed @ white
        s_11, s_1f, s_ff = float(n), float(floor.sum()), float(floor @ floor)
        s_1y, s_fy, s_yy = float(observed.sum()), float(floor @ observed), float(
            observed @ observed)
        count = white.shape[1]
        normal = np.empty((count, 3, 3))
        normal[:, 0, 0], normal[:, 0, 1], normal[:, 0, 2] = s_11, s_w1, s_1f
        normal[:, 1, 0], normal[:, 1, 1], normal[:, 1, 2] = s_w1, s_ww, s_wf
        normal[:, 2, 0], normal[:, 2, 1], normal[:, 2, 2] = s_1f, s_wf, s_ff
        right = np.stack((np.full(count, s_1y), s_wy, np.full(count, s_fy)), axis=1)
        normal += np.eye(3)[None] * 1e-6
        solution = np.linalg.solve(normal, right[..., None])[..., 0]   # (C, 3)
        residual = s_yy - (solution * right).sum(axis=1)
        contrast = solution[:, 1]
        residual[contrast < self._min_contrast] = np.inf
        best = int(np.argmin(residual))
        best_id = int(code_ids[best])
        others = residual[code_ids != best_id]
        rival = float(others.min()) if others.size else math.inf
        total = float(((observed - observed.mean()) ** 2).sum())
        fit = 1.0 - float(residual[best]) / max(total, 1e-9)
        if not math.isfinite(float(residual[best])) or fit < self._min_fit:
            return None
        if residual[best] > self._ratio * rival:
            return None
        if best_id != expected:
            return None
        rotation = int(near[best]) % 4
        return FittedTag(best_id, np.roll(quad, rotation, axis=0), np.asarray(smear), fit)


def _least_squares(design: FloatArray, observed: FloatArray) -> FloatArray:
    """Return the least-squares coefficients (normal equations, a touch of ridge)."""
    normal = design.T @ design
    normal[np.diag_indices_from(normal)] += 1e-6 * (1.0 + np.trace(normal) / normal.shape[0])
    return np.asarray(np.linalg.solve(normal, design.T @ observed), dtype=np.float64)
