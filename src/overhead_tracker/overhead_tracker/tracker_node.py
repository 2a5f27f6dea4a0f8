"""The tracker node: cameras to the site's ``states`` and ``detections``.

Thin ROS layer over ``pipeline.TrackingPipeline``: parameters, camera threads, publishers and
the ``tracker/calibrate`` service. One capture thread per camera keeps that camera's newest
frame; a processing thread takes the newest frame of every camera (waiting up to
``fusion_window_s`` for the others after the first arrives), runs one fusion step and
publishes ``states`` (header.stamp = newest frame's capture time) and one ``detections``
array per frame. A camera that fails to open or drops out is reported and reopened every
``camera_retry_s``; the others keep being served.
"""

from __future__ import annotations

from dataclasses import replace
import math
import pathlib
import threading
import time
import traceback
from typing import Any

from ament_index_python.packages import get_package_share_directory, PackageNotFoundError
import cv2
from overhead_tracker.arena import Arena, load_arena
from overhead_tracker.calibration import load_calibrations, save_calibrations
from overhead_tracker.cameras import (Camera, camera_kind, open_source, RetryingCamera,
                                      SyntheticCamera)
from overhead_tracker.detection import DICTIONARIES, REFINEMENTS, TagDetector
from overhead_tracker.errors import ArenaError, CalibrationError, CameraError, TrackerError
from overhead_tracker.filtering import FilterSettings, MOTION_MODELS
from overhead_tracker.measurement import MeasurementSettings
from overhead_tracker.pipeline import (CameraFrame, CameraResult, PipelineSettings, StepResult,
                                       TrackingPipeline)
from overhead_tracker.synthetic import Effects, overhead_view
from rcl_interfaces.msg import (FloatingPointRange, IntegerRange, ParameterDescriptor,
                                SetParametersResult)
import rclpy
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from rclpy.parameter import Parameter
from std_srvs.srv import Trigger
from swarm_msgs.msg import StateMatrix, TagDetection, TagDetectionArray
from swarm_msgs_py import qos, state_matrix

NAN9 = [math.nan] * 9


def _floats(low: float, high: float) -> list[FloatingPointRange]:
    return [FloatingPointRange(from_value=low, to_value=high, step=0.0)]


def _ints(low: int, high: int) -> list[IntegerRange]:
    return [IntegerRange(from_value=low, to_value=high, step=1)]


# name: (default, description, read_only, floating range, integer range)
PARAMETERS: dict[str, tuple[Any, str, bool, tuple[float, float] | None,
                            tuple[int, int] | None]] = {
    'site': ('site', 'Name of this site, copied into StateMatrix.site.', True, None, None),
    'leader_id': (-1, 'Id of the leader robot of this site, or -1 for none.', False, None,
                  (-1, 2 ** 31 - 1)),
    'arena_file': ('', 'Arena YAML (reference tags, robots); empty: the installed '
                   'config/arena_example.yaml.', True, None, None),
    'calibration_file': ('', 'Calibration YAML to load at start (and to write when '
                         'save_calibration is true); empty: calibrate from the reference tags.',
                         True, None, None),
    'save_calibration': (False, 'Write calibration_file after every successful calibration.',
                         False, None, None),
    'cameras': (['top'], 'Names of the cameras; each has camera.<name>.* parameters.', True,
                None, None),
    'dictionary': ('', f'Tag dictionary, one of {sorted(DICTIONARIES)}; empty: as in the '
                   'arena file.',
                   True, None, None),
    'refine': ('edge', f'Corner refinement, one of {list(REFINEMENTS)}.', True, None, None),
    'threshold_windows': ([5, 15], 'Adaptive threshold windows of the detector, odd px, evenly '
                          'spaced ([5] alone is about 35 % faster).', True, None, None),
    'lost_timeout_s': (0.5, 'A robot unseen this long is lost and left out of states, s.',
                       False, (0.01, 60.0), None),
    'reset_distance_m': (0.15, 'A jump this large restarts the track of a robot, m.', False,
                         (0.001, 10.0), None),
    'acceleration_psd': (0.2, 'Position filter process noise (white acceleration), m^2/s^3.',
                         False, (1e-6, 1e4), None),
    'motion_model': ('constant_velocity', f'Position filter model, one of {list(MOTION_MODELS)}.',
                     True, None, None),
    'jerk_psd': (5.0, 'Process noise of the constant_acceleration model (white jerk), '
                 'm^2/s^5.', False, (1e-6, 1e6), None),
    'angular_acceleration_psd': (20.0, 'Heading filter process noise, rad^2/s^3.', False,
                                 (1e-6, 1e6), None),
    'corner_sigma_px': (0.2, 'Standard deviation of a refined tag corner, px.', False,
                        (0.01, 10.0), None),
    'border_feather_px': (60.0, 'Distance from the image border over which the weight of a camera '
                          'fades out, px (0: off).', False, (0.0, 1000.0), None),
    'calibration_frames': (10, 'Frames of reference tags averaged per calibration.', True,
                           None, (1, 1000)),
    'min_reference_tags': (2, 'Fewest reference tags for a calibration.', True, None, (1, 100)),
    'recalibrate_period_s': (0.0, 'Re-estimate the homographies this often, s (0: only at '
                             'start and on request).', False, (0.0, 86400.0), None),
    'fusion_window_s': (0.01, 'After a frame arrives, wait this long for the frames of the other '
                        'cameras before a fusion step, s.', False, (0.0, 1.0), None),
    'camera_retry_s': (2.0, 'Delay before reopening a failed camera, s.', True, (0.05, 600.0),
                       None),
    'publish_detections': (True, 'Publish the raw detections.', False, None, None),
    'num_threads': (1, 'OpenCV worker threads (set once at start).', True, None, (0, 64)),
}

CAMERA_PARAMETERS: dict[str, tuple[Any, str, bool, tuple[float, float] | None,
                                   tuple[int, int] | None]] = {
    'source': ('/dev/video0', 'V4L2 device, stream URL, video file, image folder, or '
               '"synthetic" (renders ground_truth).', True, None, None),
    'fps': (30.0, 'Frame rate requested (live), media rate (files, folders), render rate '
            '(synthetic); 0: as the source gives.', True, (0.0, 1000.0), None),
    'width': (1280, 'Requested / rendered image width, px (0: as the source gives).', True, None,
              (0, 10000)),
    'height': (720, 'Requested / rendered image height, px (0: as the source gives).', True, None,
               (0, 10000)),
    'loop': (False, 'Restart a video file or folder at its end.', True, None, None),
    'latency_s': (0.0, 'Live sources: exposure-to-delivery latency subtracted from the '
                  'frame stamps, s.', True, (0.0, 5.0), None),
    'synthetic.region': ([0.0, 0.0, 0.0, 0.0], 'Synthetic view: floor region x0 y0 x1 y1 it '
                         'fits, m (all 0: the whole arena).', True, None, None),
    'synthetic.tilt_deg': (0.0, 'Synthetic view: tilt of the camera, deg.', True, (0.0, 60.0),
                           None),
    'synthetic.blur_sigma_px': (0.8, 'Synthetic view: blur, px.', True, (0.0, 10.0), None),
    'synthetic.noise_sigma': (2.0, 'Synthetic view: noise, grey levels.', True, (0.0, 100.0),
                              None),
    'synthetic.seed': (0, 'Synthetic view: noise seed.', True, None, (0, 2 ** 31 - 1)),
}


def _descriptor(description: str, read_only: bool, floats: tuple[float, float] | None,
                ints: tuple[int, int] | None) -> ParameterDescriptor:
    descriptor = ParameterDescriptor(description=description, read_only=read_only)
    if floats is not None:
        descriptor.floating_point_range = _floats(*floats)
    if ints is not None:
        descriptor.integer_range = _ints(*ints)
    return descriptor


class TrackerNode(Node):
    """Overhead cameras to the site's StateMatrix and raw tag detections."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__('tracker', **kwargs)
        try:
            self._start()
        except TrackerError:
            # Release what was created (publishers, the service) before reporting.
            self.destroy_node()
            raise

    def _start(self) -> None:
        for name, (default, text, read_only, floats, ints) in PARAMETERS.items():
            self.declare_parameter(name, default, _descriptor(text, read_only, floats, ints))
        self._camera_names = [str(n) for n in self.get_parameter('cameras').value]
        if not self._camera_names or len(set(self._camera_names)) != len(self._camera_names):
            raise TrackerError(f'parameter cameras must list unique names, got '
                               f'{self._camera_names}')
        for camera in self._camera_names:
            for name, (default, text, read_only, floats, ints) in CAMERA_PARAMETERS.items():
                self.declare_parameter(f'camera.{camera}.{name}', default,
                                       _descriptor(text, read_only, floats, ints))
        self.add_on_set_parameters_callback(self._validate_parameters)
        self.add_post_set_parameters_callback(self._apply_parameters)
        cv2.setNumThreads(int(self._param('num_threads')))

        self._site = str(self._param('site'))
        self._arena = self._load_arena()
        dictionary = str(self._param('dictionary')) or self._arena.dictionary
        refine = str(self._param('refine'))
        if refine not in REFINEMENTS:
            raise TrackerError(f'parameter refine: "{refine}" is not one of {REFINEMENTS}')
        self._calibration_file = str(self._param('calibration_file'))
        calibrations = {}
        if self._calibration_file and pathlib.Path(self._calibration_file).exists():
            calibrations = load_calibrations(self._calibration_file)
            self.get_logger().info(
                f'loaded calibrations of {sorted(calibrations)} from {self._calibration_file}')
        elif self._calibration_file:
            self.get_logger().warning(f'calibration file {self._calibration_file} does not exist '
                                      'yet: calibrating from the reference tags')
        self._pipeline = TrackingPipeline(
            self._arena, self._camera_names,
            TagDetector(dictionary, refine=refine,
                        threshold_windows=tuple(int(w) for w in
                                                self._param('threshold_windows'))),
            calibrations, self._pipeline_settings())
        self._pipeline_lock = threading.Lock()

        self._states_pub = self.create_publisher(StateMatrix, 'states', qos.STATE_QOS)
        self._detections_pub = self.create_publisher(TagDetectionArray, 'detections',
                                                     qos.DETECTION_QOS)
        self.create_service(Trigger, 'tracker/calibrate', self._on_calibrate)
        self._seq = 0
        self._stop = threading.Event()
        self._frames_ready = threading.Condition()
        self._pending: dict[str, CameraFrame] = {}
        self._last_arrival: dict[str, float] = {}
        self._dropped: dict[str, int] = dict.fromkeys(self._camera_names, 0)
        self._problems: dict[str, str] = {}
        self._last_recalibration = time.monotonic()
        self._cameras: dict[str, RetryingCamera] = {}
        self._synthetic: list[SyntheticCamera] = []
        for camera in self._camera_names:
            try:
                self._cameras[camera] = RetryingCamera(self._build_camera(camera),
                                                       float(self._param('camera_retry_s')))
            except TrackerError as error:
                self.get_logger().error(f'camera {camera} not started: {error}')
        if self._synthetic:
            self.create_subscription(StateMatrix, 'ground_truth', self._on_ground_truth,
                                     qos.STATE_QOS)
        self._threads = [threading.Thread(target=self._capture_loop, args=(camera,),
                                          name=f'capture-{name}', daemon=True)
                         for name, camera in self._cameras.items()]
        self._threads.append(threading.Thread(target=self._process_loop, name='tracking',
                                              daemon=True))
        for thread in self._threads:
            thread.start()
        self.get_logger().info(
            f'tracking site {self._site} with cameras {sorted(self._cameras)}, '
            f'{len(self._arena.robots)} robots and {len(self._arena.reference_tags)} reference '
            f'tags, dictionary {dictionary}')

    # Parameters -------------------------------------------------------------------------

    def _param(self, name: str) -> Any:
        return self.get_parameter(name).value

    def _load_arena(self) -> Arena:
        path = str(self._param('arena_file'))
        if not path:
            try:
                share = get_package_share_directory('overhead_tracker')
            except PackageNotFoundError as error:
                raise ArenaError('arena_file is empty and overhead_tracker is not installed') \
                    from error
            path = str(pathlib.Path(share) / 'config' / 'arena_example.yaml')
        return load_arena(path)

    def _pipeline_settings(self) -> PipelineSettings:
        return PipelineSettings(
            measurement=MeasurementSettings(
                corner_sigma_px=float(self._param('corner_sigma_px')),
                border_feather_px=float(self._param('border_feather_px'))),
            filtering=self._filter_settings(),
            calibration_frames=int(self._param('calibration_frames')),
            min_reference_tags=int(self._param('min_reference_tags')))

    def _filter_settings(self) -> FilterSettings:
        return FilterSettings(
            acceleration_psd=float(self._param('acceleration_psd')),
            motion_model=str(self._param('motion_model')),
            jerk_psd=float(self._param('jerk_psd')),
            angular_acceleration_psd=float(self._param('angular_acceleration_psd')),
            lost_timeout_s=float(self._param('lost_timeout_s')),
            reset_distance_m=float(self._param('reset_distance_m')))

    def _validate_parameters(self, parameters: list[Parameter]) -> SetParametersResult:
        # Ranges are in the descriptors and read-only parameters are checked at start; what
        # is left are relations between live parameters.
        values = {p.name: p.value for p in parameters}
        period = values.get('recalibrate_period_s')
        if period is not None and 0.0 < period < 1.0:
            return SetParametersResult(
                successful=False,
                reason='recalibrate_period_s must be 0 (off) or at least 1 s: it averages '
                       'calibration_frames frames each time')
        window = values.get('fusion_window_s', self._param_or_none('fusion_window_s'))
        timeout = values.get('lost_timeout_s', self._param_or_none('lost_timeout_s'))
        if window is not None and timeout is not None and window >= timeout:
            return SetParametersResult(
                successful=False,
                reason=f'fusion_window_s ({window}) must be shorter than lost_timeout_s '
                       f'({timeout})')
        return SetParametersResult(successful=True)

    def _param_or_none(self, name: str) -> Any:
        return self.get_parameter(name).value if self.has_parameter(name) else None

    def _apply_parameters(self, parameters: list[Parameter]) -> None:
        if not hasattr(self, '_pipeline'):
            return
        names = {p.name for p in parameters}
        with self._pipeline_lock:
            if names & {'lost_timeout_s', 'reset_distance_m', 'acceleration_psd', 'jerk_psd',
                        'angular_acceleration_psd'}:
                self._pipeline.tracks.set_settings(self._filter_settings())
            if names & {'corner_sigma_px', 'border_feather_px'}:
                self._pipeline.settings = replace(
                    self._pipeline.settings, measurement=self._pipeline_settings().measurement)

    # Cameras ----------------------------------------------------------------------------

    def _clock_ns(self) -> int:
        return int(self.get_clock().now().nanoseconds)

    def _build_camera(self, name: str) -> Camera:
        prefix = f'camera.{name}.'
        source = str(self._param(prefix + 'source'))
        fps = float(self._param(prefix + 'fps'))
        width, height = int(self._param(prefix + 'width')), int(self._param(prefix + 'height'))
        if camera_kind(source) != 'synthetic':
            return open_source(name, source, fps=fps, width=width, height=height,
                               clock=self._clock_ns,
                               latency_s=float(self._param(prefix + 'latency_s')))
        region = [float(v) for v in self._param(prefix + 'synthetic.region')]
        view = overhead_view(width or 1280, height or 720, self._arena.size_m,
                             tilt_deg=float(self._param(prefix + 'synthetic.tilt_deg')),
                             region=region if region[2] > region[0] else None)
        camera = SyntheticCamera(
            name, self._arena, view,
            Effects(blur_sigma_px=float(self._param(prefix + 'synthetic.blur_sigma_px')),
                    noise_sigma=float(self._param(prefix + 'synthetic.noise_sigma'))),
            fps=fps, clock=self._clock_ns, seed=int(self._param(prefix + 'synthetic.seed')))
        self._synthetic.append(camera)
        return camera

    def _report_problem(self, key: str, problem: str | None, recovered: str,
                        severity: str = 'error') -> None:
        """Log a problem once (again when it changes), and its end."""
        previous = self._problems.get(key)
        if problem is None:
            if previous is not None:
                self.get_logger().info(recovered)
                del self._problems[key]
            return
        if problem != previous:
            # One call site per severity: rclpy refuses a severity change at one site.
            if severity == 'warning':
                self.get_logger().warning(problem)
            else:
                self.get_logger().error(problem)
            self._problems[key] = problem

    def _capture_loop(self, camera: RetryingCamera) -> None:
        loop = bool(self._param(f'camera.{camera.name}.loop'))
        media_offset: int | None = None
        while not self._stop.is_set():
            waiting = camera.seconds_to_retry()
            if waiting > 0:
                self._stop.wait(min(waiting, 0.5))
                continue
            try:
                frame = camera.read()
            except CameraError as error:
                self._report_problem(f'{camera.name} frames', str(error),
                                     f'camera {camera.name}: delivering frames again')
                continue
            if frame is None:
                self.get_logger().info(f'camera {camera.name}: end of its source')
                camera.stop()
                if not loop:
                    return
                media_offset = None
                continue
            self._report_problem(f'{camera.name} frames', None,
                                 f'camera {camera.name}: delivering frames again')
            if not camera.live:
                # Media time onto the node clock, paced in real time.
                if media_offset is None:
                    media_offset = self._clock_ns() - frame.stamp_ns
                due = media_offset + frame.stamp_ns
                self._stop.wait(max(due - self._clock_ns(), 0) / 1e9)
                frame = replace(frame, stamp_ns=due)
            with self._frames_ready:
                if camera.name in self._pending:
                    self._dropped[camera.name] += 1
                    self.get_logger().warning(
                        f'frames dropped because tracking is slower than the cameras: '
                        f'{dict(self._dropped)}', throttle_duration_sec=10.0)
                self._pending[camera.name] = frame
                self._last_arrival[camera.name] = time.monotonic()
                self._frames_ready.notify_all()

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

    def _process_loop(self) -> None:
        try:
            self._process_frames()
        except BaseException:
            # A bug here would leave a node that is up but silent: stop it, loudly, so that
            # whatever supervises it sees the failure and restarts it.
            self.get_logger().fatal(f'tracking thread failed:\n{traceback.format_exc()}')
            self.context.try_shutdown()
            raise

    def _process_frames(self) -> None:
        while not self._stop.is_set():
            with self._frames_ready:
                if not self._frames_ready.wait_for(lambda: bool(self._pending)
                                                   or self._stop.is_set(), timeout=0.2):
                    continue
                window = float(self._param('fusion_window_s'))
                # Wait only for cameras that are delivering (not for a dead or ended one).
                recent = time.monotonic() - 0.5
                expected = sum(1 for t in self._last_arrival.values() if t > recent)
                self._frames_ready.wait_for(
                    lambda: len(self._pending) >= expected or self._stop.is_set(),
                    timeout=window)
                frames = list(self._pending.values())
                self._pending.clear()
            if self._stop.is_set():
                return
            with self._pipeline_lock:
                result = self._pipeline.process(frames)
                self._maybe_recalibrate()
            self._publish(result)

    def _maybe_recalibrate(self) -> None:
        period = float(self._param('recalibrate_period_s'))
        if period <= 0 or time.monotonic() - self._last_recalibration < period:
            return
        self._last_recalibration = time.monotonic()
        ok, message = self._calibrate_all()
        (self.get_logger().info if ok else self.get_logger().warning)(
            f'periodic calibration: {message}')

    def _publish(self, result: StepResult) -> None:
        for camera_result in result.cameras:
            # No poses yet (calibrating) or a frame that does not fit the calibration.
            self._report_problem(f'{camera_result.camera} poses', camera_result.error,
                                 f'camera {camera_result.camera}: arena poses available',
                                 severity='warning')
            if bool(self._param('publish_detections')):
                self._detections_pub.publish(self._detections_msg(camera_result))
        for calibration in result.calibrated:
            self.get_logger().info(
                f'camera {calibration.camera} calibrated: {calibration.reprojection_rms_mm:.3f} '
                f'mm RMS over reference tags {list(calibration.reference_ids)}')
            self._save_calibrations()
        self._report_problem(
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

    def _detections_msg(self, result: CameraResult) -> TagDetectionArray:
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
            detection.covariance = ([float(v) for v in pose.covariance.ravel()] if pose
                                    else NAN9)
            msg.detections.append(detection)
        return msg

    # Calibration ------------------------------------------------------------------------

    def _calibrate_all(self) -> tuple[bool, str]:
        reports, ok = [], True
        for camera in self._camera_names:
            try:
                calibration = self._pipeline.calibrate(camera)
                reports.append(f'{camera}: {calibration.reprojection_rms_mm:.3f} mm RMS, '
                               f'{calibration.reprojection_max_mm:.3f} mm max over tags '
                               f'{list(calibration.reference_ids)}')
            except CalibrationError as error:
                ok = False
                reports.append(str(error))
        if ok:
            self._save_calibrations()
        return ok, '; '.join(reports)

    def _save_calibrations(self) -> None:
        if not (self._calibration_file and bool(self._param('save_calibration'))):
            return
        calibrations = [c for c in (self._pipeline.calibration(n) for n in self._camera_names)
                        if c is not None]
        try:
            save_calibrations(self._calibration_file, calibrations)
        except (TrackerError, OSError) as error:
            self.get_logger().error(f'cannot write {self._calibration_file}: {error}')

    def _on_calibrate(self, request: Trigger.Request,
                      response: Trigger.Response) -> Trigger.Response:
        with self._pipeline_lock:
            response.success, response.message = self._calibrate_all()
        return response

    def destroy_node(self) -> None:
        """Stop the threads and release the cameras."""
        if hasattr(self, '_stop'):
            self._stop.set()
        if hasattr(self, '_frames_ready'):
            with self._frames_ready:
                self._frames_ready.notify_all()
        for thread in getattr(self, '_threads', []):
            thread.join(timeout=5.0)
        for camera in getattr(self, '_cameras', {}).values():
            camera.stop()
        super().destroy_node()


def main(args: list[str] | None = None) -> None:
    """Run the tracker node."""
    rclpy.init(args=args)
    try:
        node = TrackerNode()
    except TrackerError as error:
        rclpy.logging.get_logger('tracker').fatal(str(error))
        rclpy.try_shutdown()
        raise SystemExit(1) from error
    try:
        rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
