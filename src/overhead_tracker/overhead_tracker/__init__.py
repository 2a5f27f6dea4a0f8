"""overhead_tracker: overhead cameras to arena poses and velocities of every robot.

Pure modules (no rclpy, no messages):

- ``arena``: the arena file (reference tags, robot tags);
- ``detection``: tag detection with edge-fit corners;
- ``calibration``: the image-to-floor homography, the camera centre, the calibration file;
- ``intrinsics``: lens calibration from ChArUco board views;
- ``measurement``: tag and robot poses with covariance (raised tags' parallax corrected);
- ``fusion``: one measurement per robot from several cameras;
- ``filtering``: the per-robot Kalman filters;
- ``pipeline``: one fusion step, frames in, filtered states out;
- ``cameras``: camera sources (V4L2, streams, files, folders, synthetic);
- ``prefetch``: a camera read ahead (decoded) on a second thread;
- ``capture``: one capture thread per camera (retries, pacing, drops);
- ``fusion_window``: when a fusion step runs, and the tracking thread;
- ``workers``: the threads' common shape (started last) and ``stop_all`` (one deadline);
- ``settings``: the node's parameter values as the core's settings;
- ``synthetic``: rendered scenes with ground truth;
- ``offline``: the ``track``, ``calibrate`` and ``calibrate_intrinsics`` commands;
- ``errors``: ``TrackerError`` and its subclasses.

Node module (imports rclpy): ``tracker_node``, the ``tracker`` node.
"""

from overhead_tracker.arena import Arena, load_arena, parse_arena
from overhead_tracker.calibration import (CalibrationStore, CameraCalibration,
                                          estimate_calibration, load_calibrations,
                                          load_intrinsics, save_calibrations, save_intrinsics)
from overhead_tracker.detection import Detections, TagDetector
from overhead_tracker.errors import (ArenaError, CalibrationError, CameraError, DetectionError,
                                     TrackerError)
from overhead_tracker.filtering import FilterSettings, RobotEstimate
from overhead_tracker.intrinsics import BoardSpec, Intrinsics, IntrinsicsAccumulator
from overhead_tracker.measurement import MeasurementSettings, RobotMeasurement, TagPose
from overhead_tracker.pipeline import (CameraFrame, CameraResult, PipelineSettings, StepResult,
                                       TrackingPipeline)
from overhead_tracker.prefetch import PrefetchingCamera

__all__ = [
    'Arena', 'ArenaError', 'BoardSpec', 'CalibrationError', 'CalibrationStore',
    'CameraCalibration', 'CameraError', 'CameraFrame', 'CameraResult', 'DetectionError',
    'Detections', 'FilterSettings', 'Intrinsics', 'IntrinsicsAccumulator', 'MeasurementSettings',
    'PipelineSettings', 'PrefetchingCamera', 'RobotEstimate', 'RobotMeasurement', 'StepResult',
    'TagDetector', 'TagPose', 'TrackerError', 'TrackingPipeline', 'estimate_calibration',
    'load_arena', 'load_calibrations', 'load_intrinsics', 'parse_arena', 'save_calibrations',
    'save_intrinsics',
]
