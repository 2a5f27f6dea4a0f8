"""A synthetic overhead camera: renders the arena with tags at given poses, with ground truth.

(Over 400 lines on purpose: the renderer and each camera impairment work on one image in one
order, sensor last, and share its geometry.)

Pure module (OpenCV and numpy). Used by the tests, the benchmark and, as a camera source of the
tracker node, by a virtual testbed with the tracker in the loop. The renderer is geometrically
exact (pixel centres at integer coordinates, as OpenCV uses them) and supersamples each tag, so
the true image corners it returns are what a perfect detector would find.

Tags lie on the floor or are raised above it (``TagPose.height_m``, drawn on their own plane,
so their parallax is real). Effects: perspective from any camera pose (``look_at``), Gaussian
blur, sensor noise, uneven light (linear gradient and vignetting) and occluders (dark discs in
image pixels), and what real cameras add (issue 14):

* low light: ``gain`` (scene light to grey levels), ``dark_offset`` (black level), shot noise
  (``shot_noise``: variance proportional to the signal) beside the read noise ``noise_sigma``;
  the sensor saturates at 255;
* motion blur: a tag with a velocity (``TagPose.vx``, ``vy``, ``omega``) is integrated over
  ``exposure_s`` (centred on the frame time), along its path;
* rolling shutter: rows are exposed one after the other over ``readout_s`` (the middle row at
  the frame time), so a moving tag is seen at its row's time and sheared;
* lens distortion: ``dist_coeffs`` (OpenCV's k1, k2, p1, p2, k3) through the view's camera
  matrix (``true_corners(tags, dist_coeffs)`` gives the distorted corners);
* JPEG compression: ``jpeg_quality`` (``cv2.imencode``);
* occlusion: ``occluders`` (discs, a hand) and ``cables`` (dark polylines);
* glare: ``glares`` (bright blobs that saturate the sensor).

The order is that of a camera: scene (tags, occluders, cables, glare), lens distortion,
lighting, optical blur, gain and shot noise, read noise and dark offset, saturation and
quantisation, compression.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field, replace
import math

import cv2
import numpy as np
import numpy.typing as npt

from overhead_tracker.arena import Arena, tag_corners
from overhead_tracker.calibration import apply_homography
from overhead_tracker.detection import dictionary_by_name
from overhead_tracker.errors import TrackerError

FloatArray = npt.NDArray[np.float64]
ImageArray = npt.NDArray[np.uint8]


@dataclass(frozen=True)
class PinholeView:
    """An ideal pinhole camera over the arena floor (z = 0).

    Attributes:
        width: Image width, px.
        height: Image height, px.
        focal_px: Focal length, px (square pixels).
        rotation: World-to-camera rotation, 3x3 (camera x right, y down, z forward).
        eye: Camera centre in the arena frame, m (z up).

    """

    width: int
    height: int
    focal_px: float
    rotation: FloatArray
    eye: FloatArray

    @property
    def camera_matrix(self) -> FloatArray:
        """Intrinsic matrix K, px."""
        return np.array([[self.focal_px, 0.0, (self.width - 1) / 2.0],
                         [0.0, self.focal_px, (self.height - 1) / 2.0],
                         [0.0, 0.0, 1.0]])

    def floor_to_image(self, height_m: float = 0.0) -> FloatArray:
        """Homography from arena metres (x, y, 1) on the plane z = ``height_m`` to pixels."""
        translation = self.rotation @ (np.array([0.0, 0.0, height_m]) - self.eye)
        extrinsic = np.column_stack((self.rotation[:, 0], self.rotation[:, 1], translation))
        return np.asarray(self.camera_matrix @ extrinsic, dtype=np.float64)

    def project(self, points: FloatArray, height_m: float = 0.0) -> FloatArray:
        """Project arena points (N, 2), m, at height ``height_m`` to image pixels (N, 2)."""
        return apply_homography(self.floor_to_image(height_m), points)


def look_at(width: int, height: int, eye: npt.ArrayLike, target: npt.ArrayLike,
            fov_deg: float = 60.0, up: npt.ArrayLike = (0.0, 1.0, 0.0)) -> PinholeView:
    """Build a view from camera centre ``eye`` looking at ``target`` (arena m, z up).

    ``up`` is the arena direction that should point up in the image (default +y, so the image
    shows the arena as a map). ``fov_deg`` is the horizontal field of view.
    """
    eye_v = np.asarray(eye, dtype=np.float64)
    forward = np.asarray(target, dtype=np.float64) - eye_v
    forward /= np.linalg.norm(forward)
    up_v = np.asarray(up, dtype=np.float64)
    down = -(up_v - (up_v @ forward) * forward)
    if np.linalg.norm(down) < 1e-9:
        raise TrackerError('look_at: "up" is parallel to the viewing direction')
    down /= np.linalg.norm(down)
    right = np.cross(down, forward)
    rotation = np.vstack((right, down, forward))
    focal = (width / 2.0) / math.tan(math.radians(fov_deg) / 2.0)
    return PinholeView(width=width, height=height, focal_px=focal, rotation=rotation, eye=eye_v)


def overhead_view(width: int, height: int, arena_size: Sequence[float],
                  margin_m: float = 0.05, tilt_deg: float = 0.0, fov_deg: float = 60.0,
                  region: Sequence[float] | None = None,
                  up: Sequence[float] = (0.0, 1.0, 0.0)) -> PinholeView:
    """Return a view that just fits a floor region (default: the whole arena plus a margin).

    ``region`` is (x_min, y_min, x_max, y_max) in arena metres; ``tilt_deg`` tilts the camera
    about the arena x axis (the camera moves towards -y and looks back), giving perspective;
    ``up`` is the arena direction shown up in the image (+x turns the camera a quarter turn,
    for a region longer in y than in x).
    """
    x0, y0, x1, y1 = region if region is not None else (0.0, 0.0, *arena_size)
    centre = np.array([(x0 + x1) / 2.0, (y0 + y1) / 2.0, 0.0])
    corners = np.array([[x0 - margin_m, y0 - margin_m], [x1 + margin_m, y0 - margin_m],
                        [x1 + margin_m, y1 + margin_m], [x0 - margin_m, y1 + margin_m]])
    tilt = math.radians(tilt_deg)
    direction = np.array([0.0, -math.sin(tilt), math.cos(tilt)])

    def fits(distance: float) -> bool:
        view = look_at(width, height, centre + distance * direction, centre, fov_deg, up)
        pixels = view.project(corners)
        return bool((pixels[:, 0] >= 0).all() and (pixels[:, 0] <= width - 1).all()
                    and (pixels[:, 1] >= 0).all() and (pixels[:, 1] <= height - 1).all())

    low, high = 0.05, 100.0
    for _ in range(60):
        middle = (low + high) / 2.0
        low, high = (low, middle) if fits(middle) else (middle, high)
    return look_at(width, height, centre + high * direction, centre, fov_deg, up)


@dataclass(frozen=True)
class TagPose:
    """A tag to render: id, centre (m), heading of its top edge (rad), side and height (m).

    ``vx``, ``vy`` (m/s) and ``omega`` (rad/s) are the tag's velocity at the frame time: used
    only for motion blur and rolling shutter, where the tag moves linearly during the frame.
    """

    tag_id: int
    x: float
    y: float
    theta: float
    size_m: float
    height_m: float = 0.0
    vx: float = 0.0
    vy: float = 0.0
    omega: float = 0.0

    @property
    def moving(self) -> bool:
        """Return whether the tag has a velocity."""
        return (self.vx, self.vy, self.omega) != (0.0, 0.0, 0.0)

    def at(self, dt: float) -> TagPose:
        """Return the tag moved on by ``dt`` seconds (linear motion)."""
        return replace(self, x=self.x + self.vx * dt, y=self.y + self.vy * dt,
                       theta=self.theta + self.omega * dt)


@dataclass(frozen=True)
class Occluder:
    """A dark disc drawn over the image (a hand, a cable): centre and radius in px."""

    u: float
    v: float
    radius_px: float
    level: float = 40.0


@dataclass(frozen=True)
class Cable:
    """A dark polyline drawn over the image (a cable across the arena), image px."""

    points: tuple[tuple[float, float], ...]
    width_px: float = 4.0
    level: float = 30.0


@dataclass(frozen=True)
class Glare:
    """A reflection of a lamp: light added with a Gaussian profile, saturating near its centre.

    ``peak`` grey levels are added at the centre (``u``, ``v``, px), falling off with standard
    deviation ``radius_px``; with the default peak the sensor saturates within about 1.5
    radii.
    """

    u: float
    v: float
    radius_px: float
    peak: float = 400.0


@dataclass(frozen=True)
class Effects:
    """Image degradations applied by the renderer.

    Attributes:
        blur_sigma_px: Gaussian blur (optics, focus), px; 0 for none.
        noise_sigma: Sensor noise, standard deviation in 8-bit grey levels.
        light_gradient: Relative brightness change from the left to the right image edge.
        vignetting: Relative brightness loss at the image corners.
        occluders: Dark discs drawn after the tags.
        gain: Scene light to grey levels (exposure and analogue gain): below 1 a dim scene.
        dark_offset: Black level added to every pixel, grey levels.
        shot_noise: Grey levels per photo-electron: the shot noise variance is this times the
            signal (grey levels); 0 for none.
        exposure_s: Exposure time, s: moving tags blur along their path; 0 for none.
        readout_s: Rolling shutter, time from the first to the last row, s; 0 global shutter.
        dist_coeffs: Lens distortion (k1, k2[, p1, p2[, k3]]) through the view's camera
            matrix; empty for none.
        jpeg_quality: JPEG quality (1-100) the frame is compressed with; 0 for none.
        cables: Dark polylines drawn after the tags.
        glares: Bright blobs added after the tags.

    """

    blur_sigma_px: float = 0.8
    noise_sigma: float = 2.0
    light_gradient: float = 0.0
    vignetting: float = 0.0
    occluders: tuple[Occluder, ...] = field(default_factory=tuple)
    gain: float = 1.0
    dark_offset: float = 0.0
    shot_noise: float = 0.0
    exposure_s: float = 0.0
    readout_s: float = 0.0
    dist_coeffs: tuple[float, ...] = field(default_factory=tuple)
    jpeg_quality: int = 0
    cables: tuple[Cable, ...] = field(default_factory=tuple)
    glares: tuple[Glare, ...] = field(default_factory=tuple)

    def __post_init__(self) -> None:
        """Refuse impossible values, naming the field."""
        for name in ('blur_sigma_px', 'noise_sigma', 'shot_noise', 'exposure_s', 'readout_s',
                     'dark_offset'):
            if not getattr(self, name) >= 0.0:
                raise TrackerError(f'Effects.{name} must be >= 0, got {getattr(self, name)}')
        if not self.gain > 0.0:
            raise TrackerError(f'Effects.gain must be > 0, got {self.gain}')
        if len(self.dist_coeffs) not in (0, 1, 2, 4, 5):
            raise TrackerError('Effects.dist_coeffs must be (k1[, k2[, p1, p2[, k3]]]), got '
                               f'{self.dist_coeffs}')
        if not 0 <= self.jpeg_quality <= 100:
            raise TrackerError(f'Effects.jpeg_quality must be 0 (none) to 100, got '
                               f'{self.jpeg_quality}')


FLOOR_LEVEL = 120.0
WHITE_LEVEL = 225.0
BLACK_LEVEL = 25.0


class SceneRenderer:
    """Render grey overhead frames of tags on the floor or raised, seen through a PinholeView."""

    def __init__(self, view: PinholeView, dictionary: str = 'apriltag_36h11',
                 supersample: int = 4, texels_per_cell: int = 8,
                 quiet_zone_cells: int = 1) -> None:
        self.view = view
        self._dictionary = dictionary_by_name(dictionary)
        self._supersample = supersample
        self._texels = texels_per_cell
        self._quiet = quiet_zone_cells
        self._cells = self._dictionary.markerSize + 2
        self._textures: dict[int, npt.NDArray[np.float32]] = {}
        self._lighting_cache_key: tuple[float, float] | None = None
        self._gain: npt.NDArray[np.float32] | None = None
        self._floor_h = view.floor_to_image()
        self._distortion_cache: dict[tuple[float, ...],
                                     tuple[npt.NDArray[np.float32],
                                           npt.NDArray[np.float32]]] = {}

    def _texture(self, tag_id: int) -> npt.NDArray[np.float32]:
        texture = self._textures.get(tag_id)
        if texture is None:
            side = self._cells * self._texels
            marker = cv2.aruco.generateImageMarker(self._dictionary, tag_id, side, borderBits=1)
            levels = np.where(marker > 127, WHITE_LEVEL, BLACK_LEVEL).astype(np.float32)
            pad = self._quiet * self._texels
            bordered = cv2.copyMakeBorder(levels, pad, pad, pad, pad, cv2.BORDER_CONSTANT,
                                          value=WHITE_LEVEL)
            texture = np.asarray(bordered, dtype=np.float32)
            self._textures[tag_id] = texture
        return texture

    def true_corners(self, tags: Sequence[TagPose],
                     dist_coeffs: Sequence[float] = ()) -> FloatArray:
        """Exact image corners of the tags, detector order, shape (N, 4, 2), px.

        With ``dist_coeffs`` (those of ``Effects.dist_coeffs``) the corners are distorted as
        the renderer distorts the image. Motion (rolling shutter) is not applied: these are
        the corners at the frame time.
        """
        if not tags:
            return np.zeros((0, 4, 2))
        ideal = np.stack([self.view.project(tag_corners(t.x, t.y, t.theta, t.size_m),
                                            t.height_m) for t in tags])
        if not dist_coeffs:
            return ideal
        return self.distort(ideal.reshape(-1, 2), dist_coeffs).reshape(-1, 4, 2)

    def distort(self, pixels: FloatArray, dist_coeffs: Sequence[float]) -> FloatArray:
        """Map ideal pinhole pixels (N, 2) to the pixels of the distorted lens."""
        matrix = self.view.camera_matrix
        normalised = (np.asarray(pixels, dtype=np.float64).reshape(-1, 2)
                      - matrix[:2, 2]) / self.view.focal_px
        points = np.column_stack((normalised, np.ones(normalised.shape[0])))
        projected, _ = cv2.projectPoints(points, np.zeros(3), np.zeros(3), matrix,
                                         _coefficients(dist_coeffs))
        return np.asarray(projected.reshape(-1, 2), dtype=np.float64)

    def _texture_to_floor(self, tag: TagPose) -> FloatArray:
        cell_m = tag.size_m / self._cells
        total = self._cells + 2 * self._quiet
        scale = cell_m / self._texels
        # Texel (u, v), centres at integers, to tag-local (a right, b up), then to the floor.
        to_local = np.array([[scale, 0.0, (0.5 * scale) - total * cell_m / 2.0],
                             [0.0, -scale, total * cell_m / 2.0 - 0.5 * scale],
                             [0.0, 0.0, 1.0]])
        phi = tag.theta - math.pi / 2.0
        to_floor = np.array([[math.cos(phi), -math.sin(phi), tag.x],
                             [math.sin(phi), math.cos(phi), tag.y], [0.0, 0.0, 1.0]])
        return to_floor @ to_local

    def _gain_field(self, effects: Effects) -> npt.NDArray[np.float32] | None:
        key = (effects.light_gradient, effects.vignetting)
        if key == (0.0, 0.0):
            return None
        if self._gain is None or self._lighting_cache_key != key:
            u = np.linspace(-1.0, 1.0, self.view.width, dtype=np.float32)
            v = np.linspace(-1.0, 1.0, self.view.height, dtype=np.float32)
            uu, vv = np.meshgrid(u, v)
            gain = (1.0 + 0.5 * effects.light_gradient * uu) * (
                1.0 - effects.vignetting * (uu ** 2 + vv ** 2) / 2.0)
            self._gain = gain.astype(np.float32)
            self._lighting_cache_key = key
        return self._gain

    def _box(self, texture_to_image: FloatArray, side: int) -> tuple[int, int, int, int]:
        """Image pixel box (u0, v0, u1, v1) a texture covers, clipped to the image."""
        edge = np.array([[-0.5, -0.5], [side - 0.5, -0.5], [side - 0.5, side - 0.5],
                         [-0.5, side - 0.5]])
        pixels = apply_homography(texture_to_image, edge)
        return (max(int(math.floor(pixels[:, 0].min())) - 1, 0),
                max(int(math.floor(pixels[:, 1].min())) - 1, 0),
                min(int(math.ceil(pixels[:, 0].max())) + 2, self.view.width),
                min(int(math.ceil(pixels[:, 1].max())) + 2, self.view.height))

    def _texture_to_image(self, tag: TagPose) -> FloatArray:
        plane_h = (self._floor_h if tag.height_m == 0.0
                   else self.view.floor_to_image(tag.height_m))
        return np.asarray(plane_h @ self._texture_to_floor(tag), dtype=np.float64)

    def _patch(self, tag: TagPose, box: tuple[int, int, int, int]
               ) -> tuple[npt.NDArray[np.float32], npt.NDArray[np.float32]]:
        """Draw the tag into an image box: premultiplied grey and coverage, supersampled."""
        texture = self._texture(tag.tag_id)
        s = self._supersample
        u0, v0, u1, v1 = box
        # Image pixel (u, v) to supersampled patch pixel: s * (u - u0 + 0.5) - 0.5.
        to_patch = np.array([[s, 0.0, s * (0.5 - u0) - 0.5],
                             [0.0, s, s * (0.5 - v0) - 0.5], [0.0, 0.0, 1.0]])
        matrix = to_patch @ self._texture_to_image(tag)
        size = ((u1 - u0) * s, (v1 - v0) * s)
        patch = cv2.warpPerspective(texture, matrix, size, flags=cv2.INTER_LINEAR,
                                    borderMode=cv2.BORDER_CONSTANT, borderValue=0.0)
        cover = cv2.warpPerspective(np.ones_like(texture), matrix, size, flags=cv2.INTER_LINEAR,
                                    borderMode=cv2.BORDER_CONSTANT, borderValue=0.0)
        small = cv2.resize(patch, (u1 - u0, v1 - v0), interpolation=cv2.INTER_AREA)
        alpha = cv2.resize(cover, (u1 - u0, v1 - v0), interpolation=cv2.INTER_AREA)
        return (np.asarray(small, dtype=np.float32), np.asarray(alpha, dtype=np.float32))

    def _draw_tag(self, image: npt.NDArray[np.float32], tag: TagPose, effects: Effects) -> None:
        side = self._texture(tag.tag_id).shape[0]
        exposure, readout = effects.exposure_s, effects.readout_s
        if not tag.moving or (exposure == 0.0 and readout == 0.0):
            box = self._box(self._texture_to_image(tag), side)
            if box[2] > box[0] and box[3] > box[1]:
                small, alpha = self._patch(tag, box)
                region = image[box[1]:box[3], box[0]:box[2]]
                # small is premultiplied by the coverage (border value 0).
                region[:] = region * (1.0 - alpha) + small
            return
        height = self.view.height
        row_period = readout / max(height - 1, 1)

        def row_time(v: npt.ArrayLike) -> FloatArray:
            return np.asarray((np.asarray(v, dtype=np.float64) - (height - 1) / 2.0)
                              * row_period, dtype=np.float64)

        # Times the tag's rows see: those of its rows (rolling shutter) +- half the exposure;
        # twice, since the rows it covers depend on the times.
        first, last = -exposure / 2.0, exposure / 2.0
        for _ in range(2):
            boxes = [self._box(self._texture_to_image(tag.at(t)), side) for t in (first, last)]
            u0, v0 = min(b[0] for b in boxes), min(b[1] for b in boxes)
            u1, v1 = max(b[2] for b in boxes), max(b[3] for b in boxes)
            first = float(row_time(v0)) - exposure / 2.0
            last = float(row_time(v1 - 1)) + exposure / 2.0
        if u1 <= u0 or v1 <= v0:
            return
        box = (u0, v0, u1, v1)
        # Samples closer than a quarter pixel of motion (the tag's corners are the fastest).
        corners = [self.view.project(tag_corners(p.x, p.y, p.theta, p.size_m), p.height_m)
                   for p in (tag.at(first), tag.at(last))]
        travel = float(np.linalg.norm(corners[1] - corners[0], axis=1).max())
        count = int(min(max(math.ceil(travel / 0.25) + 1, 2), 96))
        times = np.linspace(first, last, count)
        step = (last - first) / (count - 1) if last > first else 1.0
        patches = [self._patch(tag.at(float(t)), box) for t in times]
        smalls = np.stack([p[0] for p in patches])          # (T, rows, columns)
        alphas = np.stack([p[1] for p in patches])
        # Per row: a box of the exposure around the row's time, interpolated between samples.
        offset = times[None, :] - row_time(np.arange(v0, v1))[:, None]
        weights = np.clip((exposure / 2.0 + step - np.abs(offset)) / step, 0.0, 1.0)
        weights /= np.maximum(weights.sum(axis=1, keepdims=True), 1e-12)
        weights_f = weights.astype(np.float32)
        small = np.einsum('rt,trc->rc', weights_f, smalls)
        alpha = np.einsum('rt,trc->rc', weights_f, alphas)
        region = image[v0:v1, u0:u1]
        region[:] = region * (1.0 - alpha) + small

    def _distortion_maps(self, dist_coeffs: tuple[float, ...]
                         ) -> tuple[npt.NDArray[np.float32], npt.NDArray[np.float32]]:
        """For each distorted pixel, the ideal pixel it shows (cached per coefficients)."""
        maps = self._distortion_cache.get(dist_coeffs)
        if maps is None:
            width, height = self.view.width, self.view.height
            uu, vv = np.meshgrid(np.arange(width, dtype=np.float64),
                                 np.arange(height, dtype=np.float64))
            matrix = self.view.camera_matrix
            distorted = np.stack(((uu - matrix[0, 2]) / self.view.focal_px,
                                  (vv - matrix[1, 2]) / self.view.focal_px), axis=-1)
            k1, k2, p1, p2, k3 = _coefficients(dist_coeffs)
            # Invert the distortion by fixed-point iteration (undistortPoints stops after 5
            # iterations by default, visibly short near the corners of a strong lens).
            x, y = distorted[..., 0].copy(), distorted[..., 1].copy()
            for _ in range(40):
                r2 = x * x + y * y
                radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
                dx = 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x)
                dy = p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y
                x_next = (distorted[..., 0] - dx) / radial
                y_next = (distorted[..., 1] - dy) / radial
                change = max(float(np.abs(x_next - x).max()), float(np.abs(y_next - y).max()))
                x, y = x_next, y_next
                if change * self.view.focal_px < 1e-4:
                    break
            ideal = np.stack((x * self.view.focal_px + matrix[0, 2],
                              y * self.view.focal_px + matrix[1, 2]), axis=-1)
            maps = (ideal[..., 0].astype(np.float32), ideal[..., 1].astype(np.float32))
            self._distortion_cache = {dist_coeffs: maps}
        return maps

    def render(self, tags: Sequence[TagPose], effects: Effects = Effects(),
               rng: np.random.Generator | None = None) -> ImageArray:
        """Render one frame (grey, uint8, height x width) with ``tags`` on the floor."""
        width, height = self.view.width, self.view.height
        image = np.full((height, width), FLOOR_LEVEL, dtype=np.float32)
        for tag in tags:
            self._draw_tag(image, tag, effects)
        for occluder in effects.occluders:
            cv2.circle(image, (int(round(occluder.u)), int(round(occluder.v))),
                       int(round(occluder.radius_px)), float(occluder.level), thickness=-1,
                       lineType=cv2.LINE_AA)
        if effects.cables:
            _draw_cables(image, effects.cables)
        for glare in effects.glares:
            _add_glare(image, glare)
        if effects.dist_coeffs:
            map_u, map_v = self._distortion_maps(tuple(effects.dist_coeffs))
            image = np.asarray(cv2.remap(image, map_u, map_v, cv2.INTER_LINEAR,
                                         borderMode=cv2.BORDER_CONSTANT,
                                         borderValue=FLOOR_LEVEL), dtype=np.float32)
        gain = self._gain_field(effects)
        if gain is not None:
            image *= gain
        if effects.blur_sigma_px > 0:
            image = np.asarray(cv2.GaussianBlur(image, (0, 0), effects.blur_sigma_px),
                               dtype=np.float32)
        if effects.gain != 1.0:
            image *= np.float32(effects.gain)
        generator = rng if rng is not None else np.random.default_rng()
        if effects.shot_noise > 0:
            shot = generator.standard_normal((height, width), dtype=np.float32)
            image += shot * np.sqrt(np.maximum(image, 0.0) * np.float32(effects.shot_noise))
        if effects.noise_sigma > 0:
            noise = generator.standard_normal((height, width), dtype=np.float32)
            image += noise * np.float32(effects.noise_sigma)
        if effects.dark_offset:
            image += np.float32(effects.dark_offset)
        frame = np.clip(image + 0.5, 0, 255).astype(np.uint8)
        if effects.jpeg_quality:
            ok, encoded = cv2.imencode('.jpg', frame,
                                       [cv2.IMWRITE_JPEG_QUALITY, effects.jpeg_quality])
            if not ok:
                raise TrackerError('synthetic camera: JPEG encoding failed')
            frame = np.asarray(cv2.imdecode(encoded, cv2.IMREAD_GRAYSCALE), dtype=np.uint8)
        return frame


def _coefficients(dist_coeffs: Sequence[float]) -> FloatArray:
    """Return OpenCV's 5 distortion coefficients from (k1[, k2[, p1, p2[, k3]]])."""
    values = np.zeros(5)
    values[:len(dist_coeffs)] = dist_coeffs
    return values


def _draw_cables(image: npt.NDArray[np.float32], cables: Sequence[Cable]) -> None:
    """Draw antialiased dark polylines (coverage from an 8-bit mask, 1/16 px positions)."""
    for cable in cables:
        mask = np.zeros(image.shape, dtype=np.uint8)
        points = np.round(np.asarray(cable.points, dtype=np.float64) * 16.0).astype(np.int32)
        cv2.polylines(mask, [points.reshape(-1, 1, 2)], False, 255,
                      thickness=max(int(round(cable.width_px)), 1), lineType=cv2.LINE_AA,
                      shift=4)
        alpha = mask.astype(np.float32) / 255.0
        image[:] = image * (1.0 - alpha) + np.float32(cable.level) * alpha


def _add_glare(image: npt.NDArray[np.float32], glare: Glare) -> None:
    """Add a Gaussian blob of light over 4 radii around its centre."""
    height, width = image.shape
    reach = 4.0 * glare.radius_px
    u0, u1 = max(int(glare.u - reach), 0), min(int(glare.u + reach) + 1, width)
    v0, v1 = max(int(glare.v - reach), 0), min(int(glare.v + reach) + 1, height)
    if u1 <= u0 or v1 <= v0:
        return
    uu, vv = np.meshgrid(np.arange(u0, u1) - glare.u, np.arange(v0, v1) - glare.v)
    profile = np.exp(-(uu ** 2 + vv ** 2) / (2.0 * glare.radius_px ** 2))
    image[v0:v1, u0:u1] += (glare.peak * profile).astype(np.float32)


def reference_poses(arena: Arena) -> list[TagPose]:
    """Return the arena's reference tags as TagPose, for rendering."""
    return [TagPose(tag_id=t.tag_id, x=t.x, y=t.y, theta=t.theta, size_m=t.size_m)
            for t in arena.reference_tags.values()]


def robot_tag_poses(arena: Arena, ids: Sequence[int], x: Sequence[float], y: Sequence[float],
                    theta: Sequence[float], velocities: npt.ArrayLike | None = None,
                    turn_rates: Sequence[float] | None = None) -> list[TagPose]:
    """Tags of robots at given robot poses (robot centre and heading), offsets applied.

    Each tag is drawn at its robot's ``tag_height_m`` above the floor (true 3-D position).
    ``velocities`` (N, 2), m/s, and ``turn_rates`` (N,), rad/s, give the tags their velocity
    (for motion blur and rolling shutter; the offset of the tag swings with the turn).

    Robots whose id the arena does not know as a robot are not drawn.
    """
    count = len(ids)
    velocity = (np.zeros((count, 2)) if velocities is None
                else np.asarray(velocities, dtype=np.float64).reshape(count, 2))
    rates = np.zeros(count) if turn_rates is None else np.asarray(turn_rates, dtype=np.float64)
    poses = []
    for k, (robot_id, rx, ry, rtheta) in enumerate(zip(ids, x, y, theta)):
        robot = arena.robot(int(robot_id))
        if robot is None:
            continue
        tag_theta = float(rtheta) - robot.heading_offset_rad
        dx, dy = robot.tag_offset_m
        cos_t, sin_t = math.cos(float(rtheta)), math.sin(float(rtheta))
        offset_x, offset_y = cos_t * dx - sin_t * dy, sin_t * dx + cos_t * dy
        rate = float(rates[k])
        poses.append(TagPose(tag_id=int(robot_id), x=float(rx) + offset_x,
                             y=float(ry) + offset_y, theta=tag_theta,
                             size_m=robot.tag_size_m, height_m=robot.tag_height_m,
                             vx=float(velocity[k, 0]) - rate * offset_y,
                             vy=float(velocity[k, 1]) + rate * offset_x, omega=rate))
    return poses


@dataclass(frozen=True)
class GroundTruth:
    """True robot states at one time.

    Attributes:
        ids: Robot ids, (N,).
        positions: Positions, (N, 2), m.
        velocities: Velocities, (N, 2), m/s.
        theta: Headings, (N,), rad.

    """

    ids: npt.NDArray[np.int64]
    positions: FloatArray
    velocities: FloatArray
    theta: FloatArray


class CircleFleet:
    """Robots driving circles laid out on a grid over the arena: a known, smooth ground truth.

    Each robot drives at its own speed (``min_speed``..``max_speed`` m/s) on a circle of radius
    ``radius_m`` about its own grid cell centre, heading along its velocity; neighbours never
    touch. Deterministic for a given seed.
    """

    def __init__(self, count: int, arena_size: Sequence[float], radius_m: float = 0.1,
                 min_speed: float = 0.05, max_speed: float = 0.3, first_id: int = 0,
                 margin_m: float = 0.25, seed: int = 0) -> None:
        rng = np.random.default_rng(seed)
        columns = int(math.ceil(math.sqrt(count * arena_size[0] / arena_size[1])))
        rows = int(math.ceil(count / columns))
        xs = np.linspace(margin_m, arena_size[0] - margin_m, columns)
        ys = np.linspace(margin_m, arena_size[1] - margin_m, rows)
        grid = np.array([(x, y) for y in ys for x in xs])[:count]
        self.ids = np.arange(first_id, first_id + count, dtype=np.int64)
        self.centres = grid
        self.radius = radius_m
        self.speeds = rng.uniform(min_speed, max_speed, count)
        self.phases = rng.uniform(-math.pi, math.pi, count)
        self.directions = rng.choice([-1.0, 1.0], count)

    @property
    def turn_rates(self) -> FloatArray:
        """Each robot's constant turn rate (its heading follows its velocity), rad/s."""
        return np.asarray(self.directions * self.speeds / self.radius, dtype=np.float64)

    def at(self, t: float) -> GroundTruth:
        """Return the states at time ``t``, s."""
        rate = self.directions * self.speeds / self.radius
        angle = self.phases + rate * t
        offset = self.radius * np.column_stack((np.cos(angle), np.sin(angle)))
        velocity = (self.radius * rate)[:, None] * np.column_stack(
            (-np.sin(angle), np.cos(angle)))
        theta = np.arctan2(velocity[:, 1], velocity[:, 0])
        return GroundTruth(ids=self.ids.copy(), positions=self.centres + offset,
                           velocities=velocity, theta=theta)
