"""The tracker node: cameras to the site's ``states`` and ``detections``.

Thin ROS layer: the parameters (one table, and one per camera), publishers, the
``ground_truth`` subscription, the ``tracker/calibrate`` service, message conversion and
logs. The work is the pure core's: ``capture`` (one thread per camera: retries, pacing,
drops), ``fusion_window`` (when a fusion step runs, the tracking thread), ``pipeline`` (one
step) and ``calibration`` (the calibration file). The node builds all of it first and starts
the threads last, so no thread sees a half-built node; ``destroy_node`` stops them within
``STOP_TIMEOUT_S``.
"""

from __future__ import annotations

from dataclasses import replace
import math
import pathlib
import threading
import traceback
from typing import Any

from ament_index_python.packages import get_package_share_directory, PackageNotFoundError
import cv2
from overhead_tracker.arena import Arena, load_arena
from overhead_tracker.calibration import CalibrationStore
from overhead_tracker.cameras import RetryingCamera, SyntheticCamera
from overhead_tracker.capture import build_camera, CaptureThread
from overhead_tracker.detection import DICTIONARIES, REFINEMENTS, TagDetector
from overhead_tracker.errors import ArenaError, TrackerError
from overhead_tracker.filtering import MOTION_MODELS
from overhead_tracker.fusion_window import FusionWindow, Periodic, StepThread
from overhead_tracker.pipeline import CameraFrame, CameraResult, StepResult, TrackingPipeline
from overhead_tracker.settings import (camera_settings, FILTER_PARAMETERS, filter_settings,
                                       MEASUREMENT_PARAMETERS, measurement_settings,
                                       pipeline_settings, relation_problem)
from overhead_tracker.workers import stop_all, Stoppable
from rcl_interfaces.msg import SetParametersResult
from rclpy.node import Node
from rclpy.parameter import Parameter
from std_srvs.srv import Trigger
from swarm_msgs.msg import StateMatrix, TagDetection, TagDetectionArray
from swarm_msgs_py import qos, state_matrix
from swarm_msgs_py.errors import ParameterError
from swarm_msgs_py.fault_log import FaultLog, log_events, START
from swarm_msgs_py.node_kit import declare, Param, run

NAN9 = [math.nan] * 9
# Longest wait of destroy_node for the capture and tracking threads, s.
STOP_TIMEOUT_S = 1.5

PARAMETERS = (
    Param('site', 'site', 'Name of this site, copied into StateMatrix.site.'),
    Param('leader_id', -1, 'Id of the leader robot of this site, or -1 for none.',
          low=-1, high=2 ** 31 - 1, live=True),
    Param('arena_file', '', 'Arena YAML (reference tags, robots); empty: the installed '
          'config/arena_example.yaml.'),
    Param('calibration_file', '', 'Calibration YAML to load at start (and to write when '
          'save_calibration is true); empty: calibrate from the reference tags.'),
    Param('save_calibration', False, 'Write calibration_file after every successful '
          'calibration.', live=True),
    Param('cameras', ['top'], 'Names of the cameras; each has camera.<name>.* parameters.'),
    Param('dictionary', '', f'Tag dictionary, one of {sorted(DICTIONARIES)}; empty: as in the '
          'arena file.'),
    Param('refine', 'edge', 'Corner refinement.', choices=REFINEMENTS),
    Param('threshold_windows', [5, 15], 'Adaptive threshold windows of the detector, odd px, '
          'evenly spaced ([5] alone is faster, finds slightly fewer tags in poor light).'),
    Param('lost_timeout_s', 0.5, 'A robot unseen this long is lost and left out of states, s.',
          low=0.01, high=60.0, live=True),
    Param('reset_distance_m', 0.15, 'A jump this large restarts the track of a robot, m.',
          low=0.001, high=10.0, live=True),
    Param('acceleration_psd', 0.2, 'Position filter process noise (white acceleration), '
          'm^2/s^3.', low=1e-6, high=1e4, live=True),
    Param('motion_model', 'constant_velocity', 'Position filter model.', choices=MOTION_MODELS),
    Param('jerk_psd', 5.0, 'Process noise of the constant_acceleration model (white jerk), '
          'm^2/s^5.', low=1e-6, high=1e6, live=True),
    Param('angular_acceleration_psd', 20.0, 'Heading filter process noise, rad^2/s^3.',
          low=1e-6, high=1e6, live=True),
    Param('corner_sigma_px', 0.2, 'Standard deviation of a refined tag corner, px.',
          low=0.01, high=10.0, live=True),
    Param('border_feather_px', 60.0, 'Distance from the image border over which the weight of '
          'a camera fades out, px (0: off).', low=0.0, high=1000.0, live=True),
    Param('calibration_frames', 10, 'Frames of reference tags averaged per calibration.',
          low=1, high=1000),
    Param('min_reference_tags', 2, 'Fewest reference tags for a calibration.', low=1, high=100),
    Param('recalibrate_period_s', 0.0, 'Re-estimate the homographies this often, s (0: only at '
          'start and on request).', low=0.0, high=86400.0, live=True),
    Param('fusion_window_s', 0.01, 'After a frame arrives, wait this long for the frames of the '
          'other cameras before a fusion step, s.', low=0.0, high=1.0, live=True),
    Param('camera_retry_s', 2.0, 'Delay before reopening a failed camera, s.',
          low=0.05, high=600.0),
    Param('publish_detections', True, 'Publish the raw detections.', live=True),
    Param('num_threads', 1, 'OpenCV worker threads (set once at start).', low=0, high=64),
)

# Declared under camera.<name>. for every name in the cameras parameter.
CAMERA_PARAMETERS = (
    Param('source', '/dev/video0', 'V4L2 device, stream URL, video file, image folder, or '
          '"synthetic" (renders ground_truth).'),
    Param('fps', 30.0, 'Frame rate requested (live), media rate (files, folders), render rate '
          '(synthetic); 0: as the source gives.', low=0.0, high=1000.0),
    Param('width', 1280, 'Requested / rendered image width, px (0: as the source gives).',
          low=0, high=10000),
    Param('height', 720, 'Requested / rendered image height, px (0: as the source gives).',
          low=0, high=10000),
    Param('loop', False, 'Restart a video file or folder at its end.'),
    Param('latency_s', 0.0, 'Live sources: exposure-to-delivery latency subtracted from the '
          'frame stamps, s.', low=0.0, high=5.0),
    Param('synthetic.region', [0.0, 0.0, 0.0, 0.0], 'Synthetic view: floor region x0 y0 x1 y1 '
          'it fits, m (all 0: the whole arena).'),
    Param('synthetic.tilt_deg', 0.0, 'Synthetic view: tilt of the camera, deg.',
          low=0.0, high=60.0),
    Param('synthetic.blur_sigma_px', 0.8, 'Synthetic view: blur, px.', low=0.0, high=10.0),
    Param('synthetic.noise_sigma', 2.0, 'Synthetic view: noise, grey levels.',
          low=0.0, high=100.0),
    Param('synthetic.seed', 0, 'Synthetic view: noise seed.', low=0, high=2 ** 31 - 1),
)


class TrackerNode(Node):
    """Overhead cameras to the site's StateMatrix and raw tag detections."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__('tracker', **kwargs)
        self._workers: list[Stoppable] = []     # the threads, built by _build and started last
        try:
            self._build()
        except BaseException:
            # E.g. Ctrl-C while the threads start: stop those that run, release the handles.
            stop_all(self._workers, STOP_TIMEOUT_S)
            super().destroy_node()
            raise

    def _build(self) -> None:
        values = declare(self, PARAMETERS)
        names = [str(n) for n in values.cameras]
        if not names or len(set(names)) != len(names):
            raise TrackerError(f'parameter cameras must list unique names, got {names}')
        settings = {name: camera_settings(declare(self, CAMERA_PARAMETERS, f'camera.{name}'))
                    for name in names}
        problem = relation_problem(values)
        if problem is not None:
            raise ParameterError(f'parameters: {problem}')
        cv2.setNumThreads(int(values.num_threads))
        self._site = str(values.site)
        arena = self._load_arena(str(values.arena_file))
        dictionary = str(values.dictionary) or arena.dictionary
        detector = TagDetector(dictionary, refine=str(values.refine),
                               threshold_windows=tuple(int(w) for w in values.threshold_windows))
        self._calibrations = CalibrationStore(str(values.calibration_file))
        loaded = self._calibrations.load()
        if loaded:
            self.get_logger().info(
                f'loaded calibrations of {sorted(loaded)} from {self._calibrations.path}')
        elif self._calibrations.path is not None:
            self.get_logger().warning(f'calibration file {self._calibrations.path} does not '
                                      'exist yet: calibrating from the reference tags')
        self._pipeline = TrackingPipeline(arena, names, detector, loaded,
                                          pipeline_settings(values),
                                          intrinsics=self._calibrations.intrinsics())
        self._pipeline_lock = threading.Lock()
        # Camera and pipeline problems, per key: a line when one starts, one when it ends.
        self._problems = FaultLog()
        # Frames dropped (tracking slower than the cameras): one line when drops start, a
        # reminder every 10 s, one when the tracking steps have seen none for 2 s.
        self.frame_drops = FaultLog(repeat_s=10.0)
        self._recalibration = Periodic()
        self._seq = 0
        self._window = FusionWindow(names)
        self._synthetic: list[SyntheticCamera] = []
        captures: list[CaptureThread] = []
        for name in names:
            try:
                camera = build_camera(name, settings[name], arena, self._clock_ns)
            except TrackerError as error:
                self.get_logger().error(f'camera {name} not started: {error}')
                continue
            if isinstance(camera, SyntheticCamera):
                self._synthetic.append(camera)
            captures.append(CaptureThread(
                RetryingCamera(camera, float(values.camera_retry_s)), self._window.put,
                self._window.dropped, _CaptureLog(self), self._clock_ns,
                loop=settings[name].loop))
        self._workers += [*captures, StepThread(self._window, self._step, self._window_s,
                                                self._on_step_failure)]

        self._states_pub = self.create_publisher(StateMatrix, 'states', qos.STATE_QOS)
        self._detections_pub = self.create_publisher(TagDetectionArray, 'detections',
                                                     qos.DETECTION_QOS)
        self.create_service(Trigger, 'tracker/calibrate', self._on_calibrate)
        if self._synthetic:
            self.create_subscription(StateMatrix, 'ground_truth', self._on_ground_truth,
                                     qos.STATE_QOS)
        self.add_on_set_parameters_callback(self._validate_parameters)
        self.add_post_set_parameters_callback(self._apply_parameters)
        started = sorted(capture.camera_name for capture in captures)
        self.get_logger().info(
            f'tracking site {self._site} with cameras {started}, {len(arena.robots)} robots '
            f'and {len(arena.reference_tags)} reference tags, dictionary {dictionary}')
        # Last: from here on frames arrive and steps run.
        for worker in self._workers:
            worker.start()

    # Parameters -------------------------------------------------------------------------

    def _param(self, name: str) -> Any:
        return self.get_parameter(name).value

    def _window_s(self) -> float:
        return float(self._param('fusion_window_s'))

    @staticmethod
    def _load_arena(path: str) -> Arena:
        if not path:
            try:
                share = get_package_share_directory('overhead_tracker')
            except PackageNotFoundError as error:
                raise ArenaError('parameter arena_file is empty and overhead_tracker is not '
                                 'installed') from error
            path = str(pathlib.Path(share) / 'config' / 'arena_example.yaml')
        return load_arena(path)

    def _validate_parameters(self, parameters: list[Parameter]) -> SetParametersResult:
        current = {name: self._param(name)
                   for name in ('recalibrate_period_s', 'fusion_window_s', 'lost_timeout_s')}
        problem = relation_problem({**current, **{p.name: p.value for p in parameters}})
        return SetParametersResult(successful=problem is None, reason=problem or '')

    def _apply_parameters(self, parameters: list[Parameter]) -> None:
        names = {p.name for p in parameters}
        values = {name: self._param(name) for name in
                  FILTER_PARAMETERS | MEASUREMENT_PARAMETERS | {'motion_model'}}
        with self._pipeline_lock:
            if names & FILTER_PARAMETERS:
                self._pipeline.tracks.set_settings(filter_settings(values))
            if names & MEASUREMENT_PARAMETERS:
                self._pipeline.settings = replace(self._pipeline.settings,
                                                  measurement=measurement_settings(values))

    # Cameras ----------------------------------------------------------------------------

    def _clock_ns(self) -> int:
        return int(self.get_clock().now().nanoseconds)

    def report(self, key: str, problem: str | None, recovered: str,
               severity: str = 'error') -> None:
        """Log a problem when it starts (a reminder with its count every 5 s), and its end."""
        if problem is None:
            for ended in self._problems.resolved(key):
                self.get_logger().info(f'{recovered} (after {ended.times})')
            return
        event = self._problems.occurred(key, key, problem)
        if event is None:
            return
        line = problem if event.kind == START else f'{problem} (goes on: {event.times})'
        # One call site per severity: rclpy refuses a severity change at one site.
        if severity == 'warning':
            self.get_logger().warning(line)
        else:
            self.get_logger().error(line)

    def _on_ground_truth(self, msg: StateMatrix) -> None:
        try:
            truth = state_matrix.from_msg(msg)
        except state_matrix.MalformedStateMatrix as error:
            self.get_logger().error(f'ground_truth rejected: {error}')
            return
        for camera in self._synthetic:
            camera.set_robots(truth.ids.tolist(), truth.positions[:, 0].tolist(),
                              truth.positions[:, 1].tolist(), truth.theta.tolist(),
                              truth.stamp_ns)

    # Processing -------------------------------------------------------------------------

    def _step(self, frames: list[CameraFrame]) -> None:
        log_events(self.get_logger(), self.frame_drops.expire())
        with self._pipeline_lock:
            result = self._pipeline.process(frames)
            if self._recalibration.due(float(self._param('recalibrate_period_s'))):
                ok, message = self._calibrate_all()
                (self.get_logger().info if ok else self.get_logger().warning)(
                    f'periodic calibration: {message}')
        self._publish(result)

    def _on_step_failure(self, error: Exception) -> None:
        if not self.context.ok():
            # Ctrl-C shuts the context down before destroy_node stops this thread: a step
            # that was publishing then fails, and that is no bug.
            return
        # A bug here would leave a node that is up but silent: stop it, loudly, so that
        # whatever supervises it sees the failure and restarts it.
        self.get_logger().fatal(
            f'tracking thread failed:\n{"".join(traceback.format_exception(error))}')
        self.context.try_shutdown()

    def _publish(self, result: StepResult) -> None:
        for camera_result in result.cameras:
            # No poses yet (calibrating) or a frame that does not fit the calibration.
            self.report(f'{camera_result.camera} poses', camera_result.error,
                        f'camera {camera_result.camera}: arena poses available',
                        severity='warning')
            if bool(self._param('publish_detections')):
                self._detections_pub.publish(detections_msg(camera_result))
        for calibration in result.calibrated:
            self.get_logger().info(
                f'camera {calibration.camera} calibrated: {calibration.reprojection_rms_mm:.3f} '
                f'mm RMS over reference tags {list(calibration.reference_ids)}')
            self._save_calibrations()
        self.report(
            'refused', f'measurements not used: {result.refused} (stale: a frame older than '
            'the robot state, e.g. a late camera; gated: an outlier)' if result.refused else None,
            'all measurements used again', severity='warning')
        if result.lost:
            self.get_logger().warning(f'robots lost (unseen for '
                                      f'{self._param("lost_timeout_s")} s): {result.lost}')
        estimates = result.estimates
        ids = [e.robot_id for e in estimates]
        leader = int(self._param('leader_id'))
        states = state_matrix.SiteStates.from_columns(
            site=self._site, seq=self._seq, stamp_ns=result.stamp_ns, frame_id='arena',
            ids=ids, x=[e.position[0] for e in estimates], y=[e.position[1] for e in estimates],
            vx=[e.velocity[0] for e in estimates], vy=[e.velocity[1] for e in estimates],
            theta=[e.theta for e in estimates],
            leader_id=leader if leader in ids else state_matrix.NO_LEADER)
        self._states_pub.publish(state_matrix.to_msg(states))
        self._seq += 1

    # Calibration ------------------------------------------------------------------------

    def _calibrate_all(self) -> tuple[bool, str]:
        ok, message = self._pipeline.calibrate_all()
        if ok:
            self._save_calibrations()
        return ok, message

    def _save_calibrations(self) -> None:
        if not bool(self._param('save_calibration')):
            return
        try:
            self._calibrations.save(self._pipeline.calibrations())
        except ArenaError as error:
            self.get_logger().error(str(error))

    def _on_calibrate(self, request: Trigger.Request,
                      response: Trigger.Response) -> Trigger.Response:
        with self._pipeline_lock:
            response.success, response.message = self._calibrate_all()
        return response

    def destroy_node(self) -> None:
        """Stop the capture and tracking threads (bounded), then release the node."""
        running = stop_all(self._workers, STOP_TIMEOUT_S)
        if running:
            self.get_logger().warning(f'threads {running} still running after '
                                      f'{STOP_TIMEOUT_S} s; left to end with the process')
        super().destroy_node()


class _CaptureLog:
    """The capture threads' reports (capture.CaptureEvents), as the node's logs."""

    def __init__(self, node: TrackerNode) -> None:
        self._node = node

    def camera_problem(self, camera: str, problem: str | None) -> None:
        """Log a camera's failure once, and its recovery."""
        self._node.report(f'{camera} frames', problem,
                          f'camera {camera}: delivering frames again')

    def source_ended(self, camera: str) -> None:
        """Log the end of a finite source."""
        self._node.get_logger().info(f'camera {camera}: end of its source')

    def frames_dropped(self, dropped: dict[str, int]) -> None:
        """Warn when tracking falls behind the cameras (a reminder every 10 s, and its end)."""
        log_events(self._node.get_logger(), [self._node.frame_drops.occurred(
            'tracking', 'frames dropped',
            f'frames dropped because tracking is slower than the cameras: {dropped}')])


def detections_msg(result: CameraResult) -> TagDetectionArray:
    """Return the TagDetectionArray of one camera's frame: pixel corners and arena poses."""
    msg = TagDetectionArray()
    msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(result.stamp_ns, 1_000_000_000)
    msg.header.frame_id = 'arena'
    poses = {tag.tag_id: tag for tag in result.tags}
    for tag_id, corners in zip(result.detections.ids.tolist(), result.detections.corners):
        detection = TagDetection(id=int(tag_id), camera=result.camera,
                                 corners_px=[float(v) for v in corners.ravel()])
        pose = poses.get(int(tag_id))
        # Not calibrated yet: pixel corners only, the arena pose is unknown (NaN).
        detection.x = pose.x if pose else math.nan
        detection.y = pose.y if pose else math.nan
        detection.theta = pose.theta if pose else math.nan
        detection.covariance = [float(v) for v in pose.covariance.ravel()] if pose else NAN9
        msg.detections.append(detection)
    return msg


def main(args: list[str] | None = None) -> None:
    """Run the tracker node until Ctrl-C or shutdown."""
    run(TrackerNode, args)
