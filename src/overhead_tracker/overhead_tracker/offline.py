"""Offline commands, without a ROS graph: ``track``, ``calibrate`` and ``calibrate_intrinsics``.

Both have the command-line shape of the project: ``*_main(argv=None) -> int``, a package
error printed as ``<prog>: <error>`` with status 1, argparse's usage errors with status 2
(and ``calibrate``'s error above ``--max-error-mm`` also with 2).

``calibrate`` estimates a camera's homography from the reference tags, writes the calibration
file and reports the reprojection error in mm (with the intrinsics of ``--intrinsics``, or else
those already in the calibration file for that camera).

``calibrate_intrinsics`` estimates the lens (camera matrix, distortion) from views of a
ChArUco board and writes them into the camera's entry of the calibration file, with the
reprojection error in px.

``track --video FILE_OR_FOLDER --arena ARENA.yaml --out poses.csv [--fps F]`` writes one row
per tracked robot per frame, columns ``t,id,x,y,theta,vx,vy`` (t in s from the first frame,
metres, rad, m/s, arena frame), from the first frame a robot is seen in: ``vx`` and ``vy`` are
empty in a track's first frame (one measurement gives no velocity). Without ``--calibration``
it first estimates the homography from the reference tags of the first frames, then tracks
from frame 0. Frames are decoded on a second thread (``prefetch``) while the previous one is
tracked (``--no-decode-thread``: in the tracking thread, for comparison).
"""

from __future__ import annotations

import argparse
import csv
import pathlib
import sys
import time

import cv2
import numpy as np
from overhead_tracker.arena import Arena, load_arena
from overhead_tracker.calibration import (CameraCalibration, estimate_calibration,
                                          load_calibrations, load_intrinsics,
                                          ReferenceAccumulator, save_calibrations,
                                          save_intrinsics)
from overhead_tracker.cameras import Camera, open_source
from overhead_tracker.detection import REFINEMENTS, TagDetector
from overhead_tracker.errors import ArenaError, CameraError, TrackerError
from overhead_tracker.filtering import FilterSettings
from overhead_tracker.intrinsics import BoardSpec, IntrinsicsAccumulator
from overhead_tracker.pipeline import PipelineSettings, StepResult, TrackingPipeline
from overhead_tracker.prefetch import PrefetchingCamera
from swarm_msgs_py.yaml_file import read_yaml

CSV_COLUMNS = ('t', 'id', 'x', 'y', 'theta', 'vx', 'vy')


def _source_and_calibration_file(parser: argparse.ArgumentParser) -> None:
    """Add the calibration commands' ``--source`` (the camera) and ``--out`` (their file)."""
    parser.add_argument('--source', required=True,
                        help='camera device, stream URL, video file or image folder')
    parser.add_argument('--out', required=True,
                        help='calibration file to write (other cameras in it are kept)')


def _common_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument('--arena', required=True, help='arena YAML file (reference tags, robots)')
    parser.add_argument('--camera', default='top', help='camera name (default: top)')
    parser.add_argument('--fps', type=float, default=0.0,
                        help="frame rate of the media (default: the file's own, or 30)")
    parser.add_argument('--dictionary', default='',
                        help="tag dictionary (default: the arena file's)")
    parser.add_argument('--refine', default='edge', choices=REFINEMENTS,
                        help='corner refinement (default: edge)')


def _open(args: argparse.Namespace, source: str) -> tuple[Arena, TagDetector, Camera]:
    """Load the arena and build the detector and the camera (not opened) the arguments name."""
    cv2.setNumThreads(1)
    arena = load_arena(args.arena)
    detector = TagDetector(args.dictionary or arena.dictionary, refine=args.refine)
    return arena, detector, open_source(args.camera, source, fps=args.fps)


def _calibrate_from(camera: Camera, arena: Arena, detector: TagDetector, frames: int,
                    intrinsics: tuple[np.ndarray, np.ndarray] | None) -> CameraCalibration:
    accumulator = ReferenceAccumulator(arena)
    size: tuple[int, int] | None = None
    camera.start()
    try:
        while accumulator.frames < frames:
            frame = camera.read()
            if frame is None:
                break
            size = (int(frame.image.shape[1]), int(frame.image.shape[0]))
            accumulator.add(detector.detect(frame.image))
    finally:
        camera.stop()
    if size is None:
        raise CameraError(f'camera {camera.name}: no frame to calibrate from')
    return estimate_calibration(
        camera.name, size, accumulator.mean_corners(), arena,
        camera_matrix=None if intrinsics is None else intrinsics[0],
        dist_coeffs=None if intrinsics is None else intrinsics[1])


def _report(calibration: CameraCalibration) -> str:
    return (f'camera {calibration.camera}: reprojection error '
            f'{calibration.reprojection_rms_mm:.3f} mm RMS, '
            f'{calibration.reprojection_max_mm:.3f} mm max, over reference tags '
            f'{list(calibration.reference_ids)}')


def _load_intrinsics(path: str) -> tuple[np.ndarray, np.ndarray]:
    document = read_yaml(path, 'intrinsics file', ArenaError)
    try:
        matrix = np.asarray(document['camera_matrix'], dtype=np.float64).reshape(3, 3)
        coefficients = np.asarray(document['dist_coeffs'], dtype=np.float64).ravel()
    except (KeyError, TypeError, ValueError) as error:
        raise ArenaError(f'{path}: needs camera_matrix (3x3) and dist_coeffs') from error
    return matrix, coefficients


def track_main(argv: list[str] | None = None) -> int:
    """Entry point of ``track``; returns the exit status."""
    parser = argparse.ArgumentParser(
        prog='track', description='Track robots in a video or image folder, write poses.csv.')
    parser.add_argument('--video', required=True, help='video file or folder of images')
    parser.add_argument('--out', required=True, help='CSV file to write')
    parser.add_argument('--calibration', default='',
                        help='calibration file (default: estimate from the reference tags)')
    parser.add_argument('--calibration-frames', type=int, default=10,
                        help='frames averaged for the calibration (default 10)')
    parser.add_argument('--lost-timeout', type=float, default=0.5,
                        help='time unseen after which a robot is lost, s (default 0.5)')
    parser.add_argument('--decode-thread', action=argparse.BooleanOptionalAction, default=True,
                        help='decode frames on a second thread (default: yes)')
    _common_arguments(parser)
    args = parser.parse_args(argv)
    try:
        arena, detector, camera = _open(args, args.video)
        if args.calibration:
            calibrations = load_calibrations(args.calibration)
            if args.camera not in calibrations:
                raise ArenaError(f'{args.calibration} has no camera "{args.camera}" '
                                 f'(has {sorted(calibrations)})')
            calibration = calibrations[args.camera]
        else:
            calibration = _calibrate_from(camera, arena, detector, args.calibration_frames, None)
        print(_report(calibration), file=sys.stderr)
        # min_updates=1: a robot's first frame is reported too (its velocity left empty).
        settings = PipelineSettings(
            filtering=FilterSettings(lost_timeout_s=args.lost_timeout, min_updates=1),
            auto_calibrate=False)
        pipeline = TrackingPipeline(arena, [args.camera], detector,
                                    {args.camera: calibration}, settings)
        reader: Camera = PrefetchingCamera(camera) if args.decode_thread else camera
        return _track(reader, pipeline, pathlib.Path(args.out))
    except TrackerError as error:
        print(f'track: {error}', file=sys.stderr)
        return 1


def _track(camera: Camera, pipeline: TrackingPipeline, out: pathlib.Path) -> int:
    frames = rows = unreadable = 0
    first: int | None = None
    started = time.perf_counter()
    camera.start()
    try:
        try:
            file = out.open('w', newline='', encoding='utf-8')
        except OSError as error:
            raise TrackerError(f'cannot write {out}: {error.strerror}') from error
        with file:
            writer = csv.writer(file)
            writer.writerow(CSV_COLUMNS)
            while True:
                try:
                    frame = camera.read()
                except CameraError as error:
                    unreadable += 1
                    print(f'track: {error}', file=sys.stderr)
                    continue
                if frame is None:
                    break
                first = frame.stamp_ns if first is None else first
                result = pipeline.process([frame])
                for camera_result in result.cameras:
                    if camera_result.error:
                        print(f'track: frame {frame.index}: {camera_result.error}',
                              file=sys.stderr)
                t = (result.stamp_ns - first) * 1e-9
                for row in _rows(pipeline, result, t):
                    writer.writerow(row)
                    rows += 1
                frames += 1
    finally:
        camera.stop()
    elapsed = time.perf_counter() - started
    print(f'track: {frames} frames, {rows} rows to {out} ({frames / max(elapsed, 1e-9):.1f} '
          f'frames/s), {unreadable} unreadable, {pipeline.tracks.lost_events} lost events',
          file=sys.stderr)
    return 0 if frames > 0 else 1


def _rows(pipeline: TrackingPipeline, result: StepResult, t: float) -> list[tuple[str, ...]]:
    """CSV rows of one step: tracks with a velocity, and tracks started in this step.

    A track of one measurement has no velocity (empty ``vx``, ``vy``) and is written only in
    the frame that measured it: predicting it to a later frame would invent its motion.
    """
    measured = {measurement.robot_id for measurement in result.measurements}
    rows: list[tuple[str, ...]] = []
    for estimate in result.estimates:
        track = pipeline.tracks.track(estimate.robot_id)
        known = track is not None and track.updates >= 2
        if not known and estimate.robot_id not in measured:
            continue
        velocity = ((f'{estimate.velocity[0]:.6f}', f'{estimate.velocity[1]:.6f}') if known
                    else ('', ''))
        rows.append((f'{t:.6f}', str(estimate.robot_id), f'{estimate.position[0]:.6f}',
                     f'{estimate.position[1]:.6f}', f'{estimate.theta:.6f}', *velocity))
    return rows


def calibrate_main(argv: list[str] | None = None) -> int:
    """Entry point of ``calibrate``; returns the exit status."""
    parser = argparse.ArgumentParser(
        prog='calibrate',
        description="Estimate a camera's image-to-arena homography from the reference tags, "
                    'write it to the calibration file and report the reprojection error (mm).')
    _source_and_calibration_file(parser)
    parser.add_argument('--frames', type=int, default=30,
                        help='frames averaged (default 30)')
    parser.add_argument('--intrinsics', default='',
                        help='optional YAML with camera_matrix and dist_coeffs (default: the '
                             "camera's intrinsics in --out, if any)")
    parser.add_argument('--max-error-mm', type=float, default=0.0,
                        help='fail (exit 2) if the RMS error is larger; 0 accepts any')
    _common_arguments(parser)
    args = parser.parse_args(argv)
    try:
        arena, detector, camera = _open(args, args.source)
        if args.intrinsics:
            intrinsics: tuple[np.ndarray, np.ndarray] | None = _load_intrinsics(args.intrinsics)
        elif pathlib.Path(args.out).exists():
            intrinsics = load_intrinsics(args.out, args.camera)
        else:
            intrinsics = None
        calibration = _calibrate_from(camera, arena, detector, args.frames, intrinsics)
    except TrackerError as error:
        print(f'calibrate: {error}', file=sys.stderr)
        return 1
    print(_report(calibration))
    if args.max_error_mm > 0 and calibration.reprojection_rms_mm > args.max_error_mm:
        print(f'calibrate: error above {args.max_error_mm} mm; {args.out} not written',
              file=sys.stderr)
        return 2
    try:
        save_calibrations(args.out, [calibration])
    except TrackerError as error:
        print(f'calibrate: {error}', file=sys.stderr)
        return 1
    print(f'wrote {args.out}')
    return 0


def _pair_of(text: str, kind: type, what: str) -> tuple:
    try:
        first, second = (kind(v) for v in text.lower().split('x'))
    except ValueError as error:
        raise argparse.ArgumentTypeError(f'{what}: expected AxB, got {text!r}') from error
    return first, second


def calibrate_intrinsics_main(argv: list[str] | None = None) -> int:
    """Entry point of ``calibrate_intrinsics``; returns the exit status."""
    parser = argparse.ArgumentParser(
        prog='calibrate_intrinsics',
        description="Estimate a camera's lens (camera matrix, distortion) from views of a "
                    'ChArUco board; write them into its entry of the calibration file.')
    _source_and_calibration_file(parser)
    parser.add_argument('--camera', default='top', help='camera name (default: top)')
    parser.add_argument('--squares', default='9x6',
                        type=lambda text: _pair_of(text, int, '--squares'),
                        help='board squares, columns x rows (default 9x6)')
    parser.add_argument('--square-m', type=float, default=0.03,
                        help='side of a square, m (default 0.03)')
    parser.add_argument('--marker-m', type=float, default=0.022,
                        help='side of a marker, m (default 0.022)')
    parser.add_argument('--board-dictionary', default='4x4_50',
                        help="the board's marker dictionary (default 4x4_50)")
    parser.add_argument('--frames', type=int, default=0,
                        help='frames read at most (default: all of a file or folder; 100 live)')
    parser.add_argument('--min-views', type=int, default=5,
                        help='fewest board views accepted (default 5)')
    parser.add_argument('--max-error-px', type=float, default=0.0,
                        help='fail (exit 2) if the RMS error is larger; 0 accepts any')
    args = parser.parse_args(argv)
    try:
        cv2.setNumThreads(1)
        spec = BoardSpec(squares=args.squares, square_m=args.square_m, marker_m=args.marker_m,
                         dictionary=args.board_dictionary)
        accumulator = IntrinsicsAccumulator(spec)
        camera = open_source(args.camera, args.source)
        limit = args.frames if args.frames > 0 else (100 if camera.live else 0)
        camera.start()
        try:
            while limit == 0 or accumulator.frames < limit:
                frame = camera.read()
                if frame is None:
                    break
                accumulator.add(frame.image)
        finally:
            camera.stop()
        intrinsics = accumulator.calibrate(args.min_views)
    except TrackerError as error:
        print(f'calibrate_intrinsics: {error}', file=sys.stderr)
        return 1
    print(f'camera {args.camera}: reprojection error {intrinsics.rms_px:.3f} px RMS over '
          f'{intrinsics.views} board views of {accumulator.frames} frames; fx '
          f'{intrinsics.camera_matrix[0, 0]:.1f}, fy {intrinsics.camera_matrix[1, 1]:.1f}, '
          f'cx {intrinsics.camera_matrix[0, 2]:.1f}, cy {intrinsics.camera_matrix[1, 2]:.1f} px, '
          f'dist {np.round(intrinsics.dist_coeffs, 4).tolist()}')
    if args.max_error_px > 0 and intrinsics.rms_px > args.max_error_px:
        print(f'calibrate_intrinsics: error above {args.max_error_px} px; {args.out} not '
              'written', file=sys.stderr)
        return 2
    try:
        removed = save_intrinsics(args.out, args.camera, intrinsics.camera_matrix,
                                  intrinsics.dist_coeffs, intrinsics.rms_px,
                                  intrinsics.image_size)
    except TrackerError as error:
        print(f'calibrate_intrinsics: {error}', file=sys.stderr)
        return 1
    print(f'wrote {args.out}' + (f'; its homography of camera {args.camera} was made without '
                                 'these intrinsics and is removed: run calibrate again'
                                 if removed else '; now run calibrate for the homography'))
    return 0
