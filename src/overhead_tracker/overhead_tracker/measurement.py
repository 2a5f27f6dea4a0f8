"""From tag corners to arena poses with covariance, and from tag poses to robot poses.

Pure module. A tag's pose comes from its four corners mapped to the floor by the camera's
homography (a raised robot tag's corners then scaled about the camera's nadir to its own
height, when the camera's intrinsics are known): the centre is the mean of the mapped corners,
the heading is the rotation that best aligns the tag's model square with them (2D Procrustes),
plus a quarter turn so that it points from the centre to the midpoint of the printed top edge.
The covariance propagates the corner noise through the homography, inflated by the fit
residual and near the image border (where the view fades out, so two overlapping cameras hand
a robot over without a jump).
"""

from __future__ import annotations

from dataclasses import dataclass
import math

import numpy as np
import numpy.typing as npt

from overhead_tracker.arena import Arena
from overhead_tracker.calibration import apply_homography, CameraCalibration
from overhead_tracker.detection import Detections
from swarm_msgs_py.angles import wrap_angle

FloatArray = npt.NDArray[np.float64]


@dataclass(frozen=True)
class TagPose:
    """One tag seen by one camera, on the arena floor.

    Attributes:
        tag_id: Tag id.
        camera: Camera name.
        corners_px: Image corners, (4, 2), px, detector order.
        x: Centre, arena x, m.
        y: Centre, arena y, m.
        theta: Heading of the printed top edge, rad, before any per-robot offset.
        covariance: Covariance of (x, y, theta), 3x3, m^2, m rad, rad^2.

    """

    tag_id: int
    camera: str
    corners_px: FloatArray
    x: float
    y: float
    theta: float
    covariance: FloatArray


@dataclass(frozen=True)
class RobotMeasurement:
    """A measured robot pose (offsets applied), at one time.

    Attributes:
        robot_id: Robot id.
        t: Measurement time, s.
        position: Robot centre (x, y), m.
        position_cov: Covariance of the position, 2x2, m^2.
        theta: Robot heading, rad.
        theta_var: Variance of the heading, rad^2.
        cameras: Names of the cameras that contributed.

    """

    robot_id: int
    t: float
    position: FloatArray
    position_cov: FloatArray
    theta: float
    theta_var: float
    cameras: tuple[str, ...]


@dataclass(frozen=True)
class MeasurementSettings:
    """Noise model of tag measurements.

    Attributes:
        corner_sigma_px: Standard deviation of one refined corner, px.
        border_feather_px: Distance from the image border over which a tag's covariance
            grows (views fade out instead of ending); 0 turns it off.
        max_border_inflation: Largest covariance factor at the border.

    """

    corner_sigma_px: float = 0.2
    border_feather_px: float = 60.0
    max_border_inflation: float = 1.0e4


def _border_factors(centres: FloatArray, image_size: tuple[int, int],
                    settings: MeasurementSettings) -> FloatArray:
    """Covariance factor per tag centre (N, 2), px: 1 inside, growing towards the border."""
    if settings.border_feather_px <= 0:
        return np.ones(centres.shape[0])
    width, height = image_size
    distance = np.minimum.reduce([centres[:, 0], centres[:, 1], width - 1 - centres[:, 0],
                                  height - 1 - centres[:, 1]])
    # Smooth (cubic) fade from 1 at the feather distance to the maximum at the border.
    s = np.clip(distance / settings.border_feather_px, 0.0, 1.0)
    weight = s * s * (3.0 - 2.0 * s)
    return np.asarray(1.0 / np.maximum(weight, 1.0 / settings.max_border_inflation),
                      dtype=np.float64)


def _jacobians(matrix: FloatArray, points: FloatArray) -> FloatArray:
    """Jacobians (N, 2, 2) of a homography at image points (N, 2): arena m per px."""
    homogeneous = points @ matrix[:, :2].T + matrix[:, 2]
    x, y, w = homogeneous[:, 0], homogeneous[:, 1], homogeneous[:, 2]
    jacobian = np.empty((points.shape[0], 2, 2))
    for row, value in ((0, x), (1, y)):
        for column in (0, 1):
            jacobian[:, row, column] = (matrix[row, column] * w
                                        - value * matrix[2, column]) / (w * w)
    return jacobian


def parallax_factors(calibration: CameraCalibration, heights: FloatArray) -> FloatArray:
    """Scale about the camera's nadir taking floor points to tags at ``heights`` (N,), m.

    The homography maps an image point to where its ray meets the floor (z = 0); the ray meets
    the plane z = h at the fraction 1 - h / H of the way from the nadir, H the camera height.
    Ones without intrinsics (the camera's position is then unknown).
    """
    centre = calibration.camera_centre()
    if centre is None:
        return np.ones_like(heights)
    return np.asarray(1.0 - heights / centre[2], dtype=np.float64)


def measure_tags(detections: Detections, calibration: CameraCalibration,
                 settings: MeasurementSettings,
                 heights: FloatArray | None = None) -> list[TagPose]:
    """Map every detected tag of one frame to an arena pose with covariance.

    ``heights`` (one per detection, m above the floor) corrects the parallax of raised tags
    when the calibration has intrinsics (see ``parallax_factors``); None: all on the floor.
    """
    if detections.count == 0:
        return []
    pixels = detections.corners
    undistorted = calibration.undistort(pixels.reshape(-1, 2)).reshape(-1, 4, 2)
    floor = apply_homography(calibration.image_to_arena,
                             undistorted.reshape(-1, 2)).reshape(-1, 4, 2)
    factors = np.ones(detections.count)
    centre_xyz = calibration.camera_centre() if heights is not None else None
    if heights is not None and centre_xyz is not None and np.any(heights != 0.0):
        factors = parallax_factors(calibration, np.asarray(heights, dtype=np.float64))
        nadir = centre_xyz[:2]
        floor = nadir + factors[:, None, None] * (floor - nadir)
    # Model square, detector order, unit half side, tag frame (+b towards the top edge).
    model = np.array([[-1.0, 1.0], [1.0, 1.0], [1.0, -1.0], [-1.0, -1.0]])
    centre = floor.mean(axis=1)                                   # (N, 2)
    centred = floor - centre[:, None, :]
    cross = (model[:, 0] * centred[..., 1] - model[:, 1] * centred[..., 0]).sum(axis=1)
    dot = (model[:, 0] * centred[..., 0] + model[:, 1] * centred[..., 1]).sum(axis=1)
    phi = np.arctan2(cross, dot)
    cos_phi, sin_phi = np.cos(phi), np.sin(phi)
    half = (cos_phi * dot + sin_phi * cross) / 8.0
    fitted = np.stack((model[:, 0] * cos_phi[:, None] - model[:, 1] * sin_phi[:, None],
                       model[:, 0] * sin_phi[:, None] + model[:, 1] * cos_phi[:, None]),
                      axis=-1) * half[:, None, None]
    fit_var = ((centred - fitted) ** 2).sum(axis=(1, 2)) / 4.0        # 8 values, 4 dof
    jacobian = _jacobians(calibration.image_to_arena,
                          undistorted.mean(axis=1)) * factors[:, None, None]
    metres_per_px2 = np.abs(np.linalg.det(jacobian))
    corner_var = np.maximum(settings.corner_sigma_px ** 2 * metres_per_px2, fit_var)
    factor = _border_factors(pixels.mean(axis=1), calibration.image_size, settings)
    scale = factor * corner_var / np.maximum(metres_per_px2, 1e-18) / 4.0
    covariance = np.zeros((detections.count, 3, 3))
    covariance[:, :2, :2] = scale[:, None, None] * (jacobian @ jacobian.transpose(0, 2, 1))
    # Procrustes rotation: var = corner var / sum of squared model radii (4 * 2 half^2).
    covariance[:, 2, 2] = factor * corner_var / np.maximum(8.0 * half * half, 1e-12)
    theta = phi + math.pi / 2.0
    return [TagPose(tag_id=int(tag_id), camera=calibration.camera, corners_px=pixels[k],
                    x=float(centre[k, 0]), y=float(centre[k, 1]),
                    theta=wrap_angle(float(theta[k])), covariance=covariance[k])
            for k, tag_id in enumerate(detections.ids.tolist())]


def robot_measurements(tags: list[TagPose], arena: Arena, t: float) -> list[RobotMeasurement]:
    """Robot poses from the tags of robots (reference and unknown tags are skipped).

    The robot heading is the tag heading plus the robot's heading offset; the robot centre is
    the tag centre minus the tag offset (given in the robot frame) rotated by that heading.
    """
    measurements = []
    for tag in tags:
        robot = arena.robot(tag.tag_id)
        if robot is None:
            continue
        theta = wrap_angle(tag.theta + robot.heading_offset_rad)
        dx, dy = robot.tag_offset_m
        cos_t, sin_t = math.cos(theta), math.sin(theta)
        offset = np.array([cos_t * dx - sin_t * dy, sin_t * dx + cos_t * dy])
        # The offset turns with the heading: its heading variance adds to the position.
        lever = np.array([-offset[1], offset[0]])
        position_cov = tag.covariance[:2, :2] + tag.covariance[2, 2] * np.outer(lever, lever)
        measurements.append(RobotMeasurement(
            robot_id=tag.tag_id, t=t, position=np.array([tag.x, tag.y]) - offset,
            position_cov=position_cov, theta=theta, theta_var=float(tag.covariance[2, 2]),
            cameras=(tag.camera,)))
    return measurements
