"""Benchmark of overhead_tracker against pupil-apriltags, side by side on the same frames.

Run from the repository root with the environment sourced::

    python bench/bench_tracker_pipeline.py [--frames 120] [--sizes 1280x720,1920x1080]
    python bench/bench_tracker_pipeline.py --track-throughput [--frames 120] [--sizes ...]

``--track-throughput`` measures the offline ``track`` command instead: the frames written as
PNG and JPEG files, then ``track`` run on each folder without and with its decode thread,
alternating, in one run (frames/s of the whole command, decoding included).

Camera impairments (issue 14)::

    python bench/bench_tracker_pipeline.py --impairments all [--frames 120] [--seed 1414]
    python bench/bench_tracker_pipeline.py --noise 5 --blur 1.3 [--motion-blur-px 8] [--jpeg 70]
        [--gain 0.4] [--dark-offset 8] [--shot-noise 0.5] [--k1 -0.15] [--k2 0.03]
        [--rolling-shutter-ms 30] [--cable] [--hand] [--glare]

renders the scene with each named impairment set (``--impairments``, comma-separated, or
``all``; see IMPAIRMENTS), or with the one set the flags describe, on frames of ``--seed``
(fleet and noise; the tests never use it), and prints per set the found %, position RMS (mm)
and heading RMS (deg) of the filtered and the raw swarmnet poses and of naive aruco.
``--motion-blur-px`` sets the exposure so that the fastest robot (0.3 m/s) smears that many
pixels (the others less, along their paths); with ``--k1``/``--k2`` the tracker is given the
lens (as ``calibrate_intrinsics`` would), with ``--rolling-shutter-ms`` its readout time
(``PipelineSettings.readout_s``). The raw rows' velocity column is of no use with a rolling
shutter (differences of poses taken at different times).

Scene (issue 4): a 2.0 x 1.5 m arena, 4 reference tags (80 mm) near the corners and 20 robots
with 40 mm AprilTag 36h11 tags driving circles at 0.05-0.3 m/s, seen at 60 fps by a camera
tilted 8 degrees, with blur (0.8 px), noise (3 grey levels) and uneven light. Frames are
rendered first, then every method runs on the same frames on one core (OpenCV and
pupil-apriltags with one thread). Printed per method: frames per second of everything it does
per frame, detection rate, position RMS (mm), heading RMS (deg), velocity median (mm/s).

Methods:
* swarmnet: the whole pipeline (aruco + edge-fit corners, homography, Kalman filters),
  default constant-velocity filter; its raw per-frame poses; the constant-acceleration
  filter option (CA); and CA with a single threshold window (threshold_windows [5]).
* naive aruco: aruco with CORNER_REFINE_SUBPIX, per-frame homography, no filter; velocity
  from raw differences (the "about 0.5 mm and 1.4 degrees" baseline of the issue).
* pupil-apriltags (decimate 1 and 2): its corners through the same homography code, no filter.
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import os
import pathlib
import sys
import tempfile
import time

import cv2
import numpy as np
from overhead_tracker.arena import Arena, parse_arena
from overhead_tracker.calibration import estimate_calibration, ReferenceAccumulator
from overhead_tracker.detection import Detections, TagDetector
from overhead_tracker.filtering import FilterSettings
from overhead_tracker.measurement import measure_tags, MeasurementSettings, robot_measurements
from overhead_tracker.offline import track_main
from overhead_tracker.pipeline import CameraFrame, PipelineSettings, TrackingPipeline
from overhead_tracker.synthetic import (Cable, CircleFleet, Effects, Glare, Occluder,
                                        overhead_view, reference_poses, robot_tag_poses,
                                        SceneRenderer)
from pupil_apriltags import Detector
from swarm_msgs_py.angles import wrap_angle

FPS = 60.0
WARMUP = 10
EFFECTS = Effects(blur_sigma_px=0.8, noise_sigma=3.0, light_gradient=0.3, vignetting=0.3)
# One pupil detector per configuration for the whole process: destroying one crashes it.
PUPIL: dict[float, Detector] = {}


def make_arena() -> Arena:
    references = [(0.06, 0.06), (1.94, 0.06), (1.94, 1.44), (0.06, 1.44)]
    return parse_arena({
        'arena': {'size_m': [2.0, 1.5], 'dictionary': 'apriltag_36h11'},
        'reference_tags': [{'id': 500 + i, 'x': x, 'y': y, 'size_m': 0.08}
                           for i, (x, y) in enumerate(references)],
        'robot_defaults': {'tag_size_m': 0.04},
        'robots': [{'id': i} for i in range(20)]}, 'bench arena')


def render(arena, size, frames, impairment=None, seed=None):
    """Frames and truths of the scene; with an impairment, its effects on frames of ``seed``."""
    view = overhead_view(size[0], size[1], arena.size_m, margin_m=0.03, tilt_deg=8.0)
    renderer = SceneRenderer(view)
    fleet = CircleFleet(20, arena.size_m, seed=3 if seed is None else seed)
    rng = np.random.default_rng(0 if seed is None else seed)
    effects = EFFECTS if impairment is None else impairment.effects(view, fleet)
    images, truths = [], []
    for k in range(frames):
        truth = fleet.at(k / FPS)
        tags = reference_poses(arena) + robot_tag_poses(
            arena, truth.ids, truth.positions[:, 0], truth.positions[:, 1], truth.theta,
            truth.velocities, fleet.turn_rates)
        frame_effects = effects if impairment is None else impairment.per_frame(
            effects, k, renderer, tags, rng)
        images.append(renderer.render(tags, frame_effects, rng))
        truths.append(truth)
    return images, truths, fleet


@dataclasses.dataclass(frozen=True)
class Impairment:
    """A set of camera impairments on top of the bench's default effects (EFFECTS)."""

    noise: float = EFFECTS.noise_sigma
    blur: float = EFFECTS.blur_sigma_px
    motion_blur_px: float = 0.0
    jpeg: int = 0
    gain: float = 1.0
    dark_offset: float = 0.0
    shot_noise: float = 0.0
    k1: float = 0.0
    k2: float = 0.0
    rolling_shutter_ms: float = 0.0
    cable: bool = False
    hand: bool = False
    glare: bool = False

    @property
    def dist_coeffs(self):
        return (self.k1, self.k2) if (self.k1, self.k2) != (0.0, 0.0) else ()

    def effects(self, view, fleet):
        """Return the effects common to all frames; the exposure gives the fastest its blur."""
        centre = np.array([[1.0, 0.75], [1.1, 0.75]])
        px_per_m = float(np.linalg.norm(np.diff(view.project(centre), axis=0))) / 0.1
        exposure = self.motion_blur_px / (px_per_m * float(fleet.speeds.max()))
        return dataclasses.replace(
            EFFECTS, noise_sigma=self.noise, blur_sigma_px=self.blur, exposure_s=exposure,
            jpeg_quality=self.jpeg, gain=self.gain, dark_offset=self.dark_offset,
            shot_noise=self.shot_noise, dist_coeffs=self.dist_coeffs,
            readout_s=self.rolling_shutter_ms * 1e-3)

    def per_frame(self, effects, k, renderer, tags, rng):
        """Occluders that move: a cable sweeping the arena, a hand, glare on 3 robot tags."""
        width, height = renderer.view.width, renderer.view.height
        corners = renderer.true_corners(tags, effects.dist_coeffs)
        robots = corners[4:].mean(axis=1)
        side = float(np.linalg.norm(corners[4, 0] - corners[4, 1]))
        cables, occluders, glares = (), (), ()
        if self.cable:
            # A cable from the top to the bottom edge, sagging, sweeping 4 px a frame.
            u = (0.15 + (k * 4.0 / width) % 0.7) * width
            cables = (Cable(tuple((u + 40.0 * math.sin(math.pi * t), t * height)
                                  for t in np.linspace(0.0, 1.0, 12)), width_px=5.0),)
        if self.hand:
            # A hand (disc of a tag's size) hovering over robot k // 20's tag, off its centre.
            target = robots[(k // 20) % robots.shape[0]]
            occluders = (Occluder(float(target[0] + 0.6 * side), float(target[1]), side * 0.8),)
        if self.glare:
            # Glare on the tags of 3 robots (changing every 10 frames), a quarter-tag wide.
            chosen = np.random.default_rng(k // 10).choice(robots.shape[0], 3, replace=False)
            glares = tuple(Glare(float(robots[i, 0] + 0.2 * side), float(robots[i, 1]),
                                 radius_px=0.12 * side) for i in chosen)
        return dataclasses.replace(effects, cables=cables, occluders=occluders, glares=glares)


IMPAIRMENTS = {
    'baseline': Impairment(),
    'noise5-blur1.3': Impairment(noise=5.0, blur=1.3),
    'motion8-jpeg70': Impairment(motion_blur_px=8.0, jpeg=70),
    'motion8': Impairment(motion_blur_px=8.0),
    'jpeg50': Impairment(jpeg=50),
    'low-light': Impairment(gain=0.35, dark_offset=8.0, shot_noise=0.5, noise=3.0),
    'distortion': Impairment(k1=-0.15, k2=0.03),
    'rolling-shutter': Impairment(rolling_shutter_ms=30.0),
    'cable': Impairment(cable=True),
    'hand': Impairment(hand=True),
    'glare': Impairment(glare=True),
}


class Scores:
    """Error accumulator of one method."""

    def __init__(self):
        self.position, self.heading, self.velocity = [], [], []
        self.found = self.expected = 0

    def row(self, name, fps):
        def rms(values):
            return math.sqrt(float(np.mean(np.square(values)))) if values else math.nan
        velocity = float(np.median(self.velocity)) * 1e3 if self.velocity else math.nan
        return (f'{name:<26} {fps:8.1f} {self.found / max(self.expected, 1) * 100:9.2f} '
                f'{rms(self.position) * 1e3:10.3f} {math.degrees(rms(self.heading)):9.2f} '
                f'{velocity:10.1f}')


def score_raw(scores, measurements, truth, previous, mid_velocity):
    """Per-frame measurements; velocity from differences with the previous frame."""
    scores.expected += truth.ids.shape[0]
    scores.found += len(measurements)
    for m in measurements:
        scores.position.append(np.linalg.norm(m.position - truth.positions[m.robot_id]))
        scores.heading.append(wrap_angle(m.theta - truth.theta[m.robot_id]))
        if m.robot_id in previous:
            velocity = (m.position - previous[m.robot_id]) * FPS
            scores.velocity.append(np.linalg.norm(velocity - mid_velocity[m.robot_id]))
    return {m.robot_id: m.position for m in measurements}


def score_filtered(scores, result, truth):
    """Score filtered estimates against the truth at the frame time."""
    scores.expected += truth.ids.shape[0]
    scores.found += len(result.measurements)
    for e in result.estimates:
        scores.position.append(np.linalg.norm(e.position - truth.positions[e.robot_id]))
        scores.heading.append(wrap_angle(e.theta - truth.theta[e.robot_id]))
        scores.velocity.append(np.linalg.norm(e.velocity - truth.velocities[e.robot_id]))


def calibrate(arena, images, detect, size, lens=(None, None)):
    accumulator = ReferenceAccumulator(arena)
    for image in images[:WARMUP]:
        accumulator.add(detect(image))
    return estimate_calibration('top', size, accumulator.mean_corners(), arena,
                                camera_matrix=lens[0], dist_coeffs=lens[1])


def pupil_detect(decimate):
    detector = PUPIL.setdefault(decimate, Detector(families='tag36h11', nthreads=1,
                                                   quad_decimate=decimate, refine_edges=1))

    def detect(image):
        found = detector.detect(image)
        if not found:
            return Detections.empty()
        # pupil's corners run the other way round from another corner, 0.5 px off OpenCV's
        # pixel-centre convention (checked against the renderer's exact corners).
        corners = np.stack([np.asarray(d.corners)[[1, 0, 3, 2]] - 0.5 for d in found])
        return Detections(ids=np.array([d.tag_id for d in found]), corners=corners)
    return detect


class Swarmnet:
    """The whole pipeline; scores its filtered estimates (and, optionally, raw poses)."""

    def __init__(self, name, arena, images, motion_model, raw_name=None, windows=(5, 15),
                 lens=(None, None), readout_s=0.0):
        detector = TagDetector(refine='edge', threshold_windows=windows)
        size = (images[0].shape[1], images[0].shape[0])
        self.calibration = calibrate(arena, images, detector.detect, size, lens)
        settings = PipelineSettings(filtering=FilterSettings(motion_model=motion_model),
                                    readout_s=readout_s)
        self.pipeline = TrackingPipeline(arena, ['top'], detector, {'top': self.calibration},
                                         settings)
        self.rows = {name: Scores()}
        self.raw_name = raw_name
        if raw_name:
            self.rows[raw_name] = Scores()
        self.name = name
        self.previous: dict = {}
        self.seconds = 0.0

    def step(self, k, image):
        started = time.perf_counter()
        result = self.pipeline.process([CameraFrame('top', image, int(k * 1e9 / FPS))])
        self.seconds += time.perf_counter() - started
        return result

    def score(self, k, result, truths):
        score_filtered(self.rows[self.name], result, truths[k])
        if self.raw_name:
            mid = (truths[k].velocities + truths[k - 1].velocities) / 2.0
            self.previous = score_raw(self.rows[self.raw_name], result.measurements, truths[k],
                                      self.previous, mid)


class PerFrame:
    """A detector's corners through the same homography, per frame, no filter."""

    def __init__(self, name, arena, images, detect, lens=(None, None)):
        self.arena = arena
        self.detect = detect
        size = (images[0].shape[1], images[0].shape[0])
        self.calibration = calibrate(arena, images, detect, size, lens)
        self.settings = MeasurementSettings()
        self.name = name
        self.rows = {name: Scores()}
        self.previous: dict = {}
        self.seconds = 0.0

    def step(self, k, image):
        started = time.perf_counter()
        tags = measure_tags(self.detect(image), self.calibration, self.settings)
        measurements = robot_measurements(tags, self.arena, k / FPS)
        self.seconds += time.perf_counter() - started
        return measurements

    def score(self, k, measurements, truths):
        mid = (truths[k].velocities + truths[k - 1].velocities) / 2.0
        self.previous = score_raw(self.rows[self.name], measurements, truths[k], self.previous,
                                  mid)


def arena_document(arena: Arena) -> dict:
    return {'arena': {'size_m': list(arena.size_m), 'dictionary': arena.dictionary},
            'reference_tags': [{'id': t.tag_id, 'x': t.x, 'y': t.y, 'theta': t.theta,
                                'size_m': t.size_m} for t in arena.reference_tags.values()],
            'robot_defaults': {'tag_size_m': 0.04},
            'robots': [{'id': i} for i in sorted(arena.robots)]}


def track_throughput(arena, sizes, frames, repeats=2):
    """Frames/s of ``track`` on PNG and JPEG folders, without and with the decode thread."""
    import yaml
    with tempfile.TemporaryDirectory() as directory:
        root = pathlib.Path(directory)
        arena_file = root / 'arena.yaml'
        arena_file.write_text(yaml.safe_dump(arena_document(arena)), encoding='utf-8')
        print(f'{"size":<10} {"format":<6} {"decode":<14} {"track fps":>10} '
              f'{"decode-only fps":>16}')
        for size in sizes:
            images, _, _ = render(arena, size, frames)
            for suffix, flags in (('png', []), ('jpg', [cv2.IMWRITE_JPEG_QUALITY, 95])):
                folder = root / f'{size[0]}x{size[1]}-{suffix}'
                folder.mkdir()
                for k, image in enumerate(images):
                    cv2.imwrite(str(folder / f'{k:05d}.{suffix}'), image, flags)
                files = sorted(folder.iterdir())
                started = time.perf_counter()
                for file in files:
                    cv2.imread(str(file), cv2.IMREAD_GRAYSCALE)
                decode_fps = len(files) / (time.perf_counter() - started)
                seconds = {'same thread': 0.0, 'second thread': 0.0}
                for _ in range(repeats):
                    for option, name in (('--no-decode-thread', 'same thread'),
                                         ('--decode-thread', 'second thread')):
                        started = time.perf_counter()
                        status = track_main(['--video', str(folder), '--arena', str(arena_file),
                                             '--out', str(root / 'poses.csv'), '--fps', str(FPS),
                                             option])
                        seconds[name] += time.perf_counter() - started
                        if status != 0:
                            raise SystemExit(f'track failed on {folder}')
                for name, total in seconds.items():
                    print(f'{size[0]}x{size[1]:<5} {suffix:<6} {name:<14} '
                          f'{repeats * frames / total:>10.1f} {decode_fps:>16.1f}')


def run_methods(methods, images, truths):
    """Run the methods round robin over the frames, scoring after the warm-up."""
    # Round robin, frame by frame, starting with another method each frame: a load change
    # on the shared cores, or the cost of being first to touch a frame, hits every method.
    for k, image in enumerate(images):
        start = k % len(methods)
        for method in methods[start:] + methods[:start]:
            result = method.step(k, image)
            if k >= WARMUP:
                method.score(k, result, truths)


def impairment_runs(arena, impairments, size, frames, seed):
    """Per impairment set: found %, position and heading RMS of swarmnet and naive aruco."""
    print(f'{size[0]}x{size[1]}, {frames} frames at {FPS:.0f} fps, 20 robots, seed {seed} '
          f'(first {WARMUP} frames calibrate and are not scored)')
    print(f'{"impairment":<18} {"method":<26} {"fps":>8} {"found %":>9} {"pos mm":>10} '
          f'{"head deg":>9} {"vel mm/s":>10}')
    for name, impairment in impairments.items():
        images, truths, _ = render(arena, size, frames, impairment, seed)
        view = overhead_view(size[0], size[1], arena.size_m, margin_m=0.03, tilt_deg=8.0)
        lens = ((view.camera_matrix, np.array(impairment.dist_coeffs + (0.0,) * 3)[:5])
                if impairment.dist_coeffs else (None, None))
        methods = [Swarmnet('swarmnet (filtered)', arena, images, 'constant_velocity',
                            raw_name='swarmnet (raw, no filter)', lens=lens,
                            readout_s=impairment.rolling_shutter_ms * 1e-3),
                   PerFrame('naive aruco subpix', arena, images,
                            TagDetector(refine='subpix').detect, lens=lens)]
        run_methods(methods, images, truths)
        for method in methods:
            fps = len(images) / method.seconds
            for row_name, scores in method.rows.items():
                print(f'{name:<18} ' + scores.row(row_name, fps))
        sys.stdout.flush()


def impairment_from_flags(args):
    fields = {f.name: getattr(args, f.name) for f in dataclasses.fields(Impairment)
              if getattr(args, f.name) is not None}
    return Impairment(**fields) if fields else None


def main() -> None:
    """Render, run every method, print the table."""
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--frames', type=int, default=120)
    parser.add_argument('--sizes', help='frame sizes, WxH comma-separated (default '
                        '1280x720,1920x1080; impairment runs 1280x720)')
    parser.add_argument('--track-throughput', action='store_true',
                        help='measure the track command with and without its decode thread')
    parser.add_argument('--impairments', default='',
                        help=f'named impairment sets, comma-separated, or all: '
                             f'{", ".join(IMPAIRMENTS)}')
    parser.add_argument('--seed', type=int, default=1414,
                        help='fleet and noise seed of the impairment runs')
    parser.add_argument('--noise', type=float, help='read noise sigma, grey levels')
    parser.add_argument('--blur', type=float, help='optical blur sigma, px')
    parser.add_argument('--motion-blur-px', type=float,
                        help='motion blur of the fastest robot, px')
    parser.add_argument('--jpeg', type=int, help='JPEG quality')
    parser.add_argument('--gain', type=float, help='light to grey levels (low light < 1)')
    parser.add_argument('--dark-offset', type=float, help='black level, grey levels')
    parser.add_argument('--shot-noise', type=float, help='grey levels per photo-electron')
    parser.add_argument('--k1', type=float, help='radial distortion k1')
    parser.add_argument('--k2', type=float, help='radial distortion k2')
    parser.add_argument('--rolling-shutter-ms', type=float, help='readout time, ms')
    parser.add_argument('--cable', action='store_const', const=True,
                        help='a cable sweeping over the arena')
    parser.add_argument('--hand', action='store_const', const=True,
                        help='a hand over a robot tag')
    parser.add_argument('--glare', action='store_const', const=True,
                        help='glare on 3 robot tags')
    args = parser.parse_args()
    cv2.setNumThreads(1)
    arena = make_arena()
    flagged = impairment_from_flags(args)
    if args.impairments or flagged is not None:
        names = list(IMPAIRMENTS) if args.impairments == 'all' else [
            n for n in args.impairments.split(',') if n]
        unknown = [n for n in names if n not in IMPAIRMENTS]
        if unknown:
            parser.error(f'unknown impairment sets {unknown}; known: {list(IMPAIRMENTS)}')
        chosen = {n: IMPAIRMENTS[n] for n in names}
        if flagged is not None:
            chosen['flags'] = flagged
        for size_text in (args.sizes or '1280x720').split(','):
            impairment_runs(arena, chosen, tuple(int(v) for v in size_text.split('x')),
                            args.frames, args.seed)
        sys.stdout.flush()
        os._exit(0)
    args.sizes = args.sizes or '1280x720,1920x1080'
    if args.track_throughput:
        track_throughput(arena, [tuple(int(v) for v in text.split('x'))
                                 for text in args.sizes.split(',')], args.frames)
        sys.stdout.flush()
        os._exit(0)
    print(__doc__.split('\n\n')[3].replace('\n', ' '))
    print(f'OpenCV threads: {cv2.getNumThreads()}; timings are of this run only (shared cores).')
    for size_text in args.sizes.split(','):
        size = tuple(int(v) for v in size_text.split('x'))
        images, truths, _ = render(arena, size, args.frames)
        print(f'\n{size[0]}x{size[1]}, {args.frames} frames at {FPS:.0f} fps, 20 robots '
              f'(first {WARMUP} frames calibrate and are not scored)')
        print(f'{"method":<26} {"fps":>8} {"found %":>9} {"pos mm":>10} {"head deg":>9} '
              f'{"vel mm/s":>10}')
        methods = [
            Swarmnet('swarmnet (filtered)', arena, images, 'constant_velocity',
                     raw_name='swarmnet (raw, no filter)'),
            Swarmnet('swarmnet (CA filter)', arena, images, 'constant_acceleration'),
            Swarmnet('swarmnet (CA, window 5)', arena, images, 'constant_acceleration',
                     windows=(5,)),
            PerFrame('naive aruco subpix', arena, images, TagDetector(refine='subpix').detect),
            PerFrame('pupil-apriltags dec 1', arena, images, pupil_detect(1.0)),
            PerFrame('pupil-apriltags dec 2', arena, images, pupil_detect(2.0)),
        ]
        run_methods(methods, images, truths)
        for method in methods:
            fps = len(images) / method.seconds
            for name, scores in method.rows.items():
                print(scores.row(name, fps))
        print(f'(swarmnet calibration: {methods[0].calibration.reprojection_rms_mm:.3f} mm RMS '
              'reprojection error)')
    sys.stdout.flush()
    # pupil-apriltags crashes when its detectors are destroyed at exit (pupil-labs/apriltags
    # #46): leave without running the destructors.
    os._exit(0)


if __name__ == '__main__':
    main()
