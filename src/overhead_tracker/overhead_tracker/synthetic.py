"""A synthetic overhead camera: renders the arena with tags at given poses, with ground truth.

Pure module (OpenCV and numpy). Used by the tests, the benchmark and, as a camera source of the
tracker node, by a virtual testbed with the tracker in the loop. The renderer is geometrically
exact (pixel centres at integer coordinates, as OpenCV uses them) and supersamples each tag, so
the true image corners it returns are what a perfect detector would find.

Tags lie on the floor or are raised above it (``TagPose.height_m``, drawn on their own plane,
so their parallax is real). Effects: perspective from any camera pose (``look_at``), Gaussian
blur, sensor noise, uneven light (linear gradient and vignetting) and occluders (dark discs in
image pixels).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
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
    """A tag to render: id, centre (m), heading of its top edge (rad), side and height (m)."""

    tag_id: int
    x: float
    y: float
    theta: float
    size_m: float
    height_m: float = 0.0


@dataclass(frozen=True)
class Occluder:
    """A dark disc drawn over the image (a hand, a cable): centre and radius in px."""

    u: float
    v: float
    radius_px: float
    level: float = 40.0


@dataclass(frozen=True)
class Effects:
    """Image degradations applied by the renderer.

    Attributes:
        blur_sigma_px: Gaussian blur (optics, focus), px; 0 for none.
        noise_sigma: Sensor noise, standard deviation in 8-bit grey levels.
        light_gradient: Relative brightness change from the left to the right image edge.
        vignetting: Relative brightness loss at the image corners.
        occluders: Dark discs drawn after the tags.

    """

    blur_sigma_px: float = 0.8
    noise_sigma: float = 2.0
    light_gradient: float = 0.0
    vignetting: float = 0.0
    occluders: tuple[Occluder, ...] = field(default_factory=tuple)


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

    def true_corners(self, tags: Sequence[TagPose]) -> FloatArray:
        """Exact image corners of the tags, detector order, shape (N, 4, 2), px."""
        if not tags:
            return np.zeros((0, 4, 2))
        return np.stack([self.view.project(tag_corners(t.x, t.y, t.theta, t.size_m),
                                           t.height_m) for t in tags])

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

    def render(self, tags: Sequence[TagPose], effects: Effects = Effects(),
               rng: np.random.Generator | None = None) -> ImageArray:
        """Render one frame (grey, uint8, height x width) with ``tags`` on the floor."""
        width, height, s = self.view.width, self.view.height, self._supersample
        image = np.full((height, width), FLOOR_LEVEL, dtype=np.float32)
        for tag in tags:
            texture = self._texture(tag.tag_id)
            plane_h = (self._floor_h if tag.height_m == 0.0
                       else self.view.floor_to_image(tag.height_m))
            texture_to_image = plane_h @ self._texture_to_floor(tag)
            side = texture.shape[0]
            edge = np.array([[-0.5, -0.5], [side - 0.5, -0.5], [side - 0.5, side - 0.5],
                             [-0.5, side - 0.5]])
            pixels = apply_homography(texture_to_image, edge)
            u0 = max(int(math.floor(pixels[:, 0].min())) - 1, 0)
            v0 = max(int(math.floor(pixels[:, 1].min())) - 1, 0)
            u1 = min(int(math.ceil(pixels[:, 0].max())) + 2, width)
            v1 = min(int(math.ceil(pixels[:, 1].max())) + 2, height)
            if u1 <= u0 or v1 <= v0:
                continue
            # Image pixel (u, v) to supersampled patch pixel: s * (u - u0 + 0.5) - 0.5.
            to_patch = np.array([[s, 0.0, s * (0.5 - u0) - 0.5],
                                 [0.0, s, s * (0.5 - v0) - 0.5], [0.0, 0.0, 1.0]])
            matrix = to_patch @ texture_to_image
            size = ((u1 - u0) * s, (v1 - v0) * s)
            patch = cv2.warpPerspective(texture, matrix, size, flags=cv2.INTER_LINEAR,
                                        borderMode=cv2.BORDER_CONSTANT, borderValue=0.0)
            cover = cv2.warpPerspective(np.ones_like(texture), matrix, size,
                                        flags=cv2.INTER_LINEAR,
                                        borderMode=cv2.BORDER_CONSTANT, borderValue=0.0)
            small = cv2.resize(patch, (u1 - u0, v1 - v0), interpolation=cv2.INTER_AREA)
            alpha = cv2.resize(cover, (u1 - u0, v1 - v0), interpolation=cv2.INTER_AREA)
            region = image[v0:v1, u0:u1]
            # patch is premultiplied by the coverage (border value 0).
            region[:] = region * (1.0 - alpha) + small
        for occluder in effects.occluders:
            cv2.circle(image, (int(round(occluder.u)), int(round(occluder.v))),
                       int(round(occluder.radius_px)), float(occluder.level), thickness=-1,
                       lineType=cv2.LINE_AA)
        gain = self._gain_field(effects)
        if gain is not None:
            image *= gain
        if effects.blur_sigma_px > 0:
            image = np.asarray(cv2.GaussianBlur(image, (0, 0), effects.blur_sigma_px),
                               dtype=np.float32)
        if effects.noise_sigma > 0:
            generator = rng if rng is not None else np.random.default_rng()
            noise = generator.standard_normal((height, width), dtype=np.float32)
            image += noise * np.float32(effects.noise_sigma)
        return np.clip(image + 0.5, 0, 255).astype(np.uint8)


def reference_poses(arena: Arena) -> list[TagPose]:
    """Return the arena's reference tags as TagPose, for rendering."""
    return [TagPose(tag_id=t.tag_id, x=t.x, y=t.y, theta=t.theta, size_m=t.size_m)
            for t in arena.reference_tags.values()]


def robot_tag_poses(arena: Arena, ids: Sequence[int], x: Sequence[float], y: Sequence[float],
                    theta: Sequence[float]) -> list[TagPose]:
    """Tags of robots at given robot poses (robot centre and heading), offsets applied.

    Each tag is drawn at its robot's ``tag_height_m`` above the floor (true 3-D position).

    Robots whose id the arena does not know as a robot are not drawn.
    """
    poses = []
    for robot_id, rx, ry, rtheta in zip(ids, x, y, theta):
        robot = arena.robot(int(robot_id))
        if robot is None:
            continue
        tag_theta = float(rtheta) - robot.heading_offset_rad
        dx, dy = robot.tag_offset_m
        cos_t, sin_t = math.cos(float(rtheta)), math.sin(float(rtheta))
        poses.append(TagPose(tag_id=int(robot_id), x=float(rx) + cos_t * dx - sin_t * dy,
                             y=float(ry) + sin_t * dx + cos_t * dy, theta=tag_theta,
                             size_m=robot.tag_size_m, height_m=robot.tag_height_m))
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
