"""Camera sources with frame timestamps, and the synthetic camera.

Pure module. Every source (whatever ``cv2.VideoCapture`` opens, image folders, the synthetic
camera) implements the ``Camera`` protocol; ``camera_kind`` picks the kind of a source string
and ``open_source`` builds its camera (all kinds but the synthetic one):

* ``synthetic``: the synthetic camera (``SyntheticCamera``: renders robots at poses given with
  ``set_robots``);
* ``/dev/video*`` or a number: a V4L2 device (live);
* ``scheme://...``: a stream URL (RTSP, HTTP; live);
* a directory: an image folder (files sorted by name; finite);
* anything else: a video file (finite).

Live sources stamp each frame with ``clock()`` (ns) right after it is grabbed, minus the
camera's known latency (exposure to delivery; measure it once, e.g. by filming a clock on a
screen). Finite sources stamp frame k with its media time, k / fps (``fps`` given, else the
file's own rate, else 30), from 0; the caller moves that onto its clock. ``read`` returns
None at the end of a finite source and raises CameraError when a source cannot be opened or
stops delivering frames; ``RetryingCamera`` reopens such a source after a delay.

No read blocks for long: files and folders do not wait; OpenCV bounds a V4L2 grab (its select
timeout, 10 s unless ``OPENCV_VIDEOIO_V4L_SELECT_TIMEOUT`` says otherwise); a stream is opened
with ``STREAM_OPEN_TIMEOUT_S`` and read with ``STREAM_READ_TIMEOUT_S``; the synthetic camera's
waits (pacing, newer poses) end at once on ``cancel``. A camera is started, read and stopped
by one thread (its capture thread); ``cancel`` is the one method another thread may call.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
import pathlib
import re
import threading
import time
from typing import Protocol

import cv2
import numpy as np

from overhead_tracker.arena import Arena
from overhead_tracker.errors import CameraError
from overhead_tracker.pipeline import CameraFrame
from overhead_tracker.synthetic import (Effects, PinholeView, reference_poses, robot_tag_poses,
                                        SceneRenderer)

Clock = Callable[[], int]
# Longest wait for a stream URL to open, and for its next frame, s (a silent stream is then a
# failed camera, reopened after the retry delay).
STREAM_OPEN_TIMEOUT_S = 10.0
STREAM_READ_TIMEOUT_S = 5.0
IMAGE_SUFFIXES = ('.png', '.jpg', '.jpeg', '.bmp', '.tif', '.tiff', '.pgm', '.ppm')


class Camera(Protocol):
    """A source of timestamped frames."""

    name: str
    live: bool

    def start(self) -> None:
        """Open the source; raise CameraError naming it if that fails."""

    def read(self) -> CameraFrame | None:
        """Return the next frame, None at the end of a finite source; CameraError on failure."""

    def stop(self) -> None:
        """Release the source (idempotent)."""

    def cancel(self) -> None:
        """End a wait inside ``read`` now, and every later one (thread-safe; for shutdown)."""


def camera_kind(source: str) -> str:
    """Return the kind of camera a source string names.

    One of ``synthetic``, ``v4l2``, ``stream``, ``folder`` and ``video``.
    """
    if source == 'synthetic':
        return 'synthetic'
    if re.fullmatch(r'\d+', source) or source.startswith('/dev/video'):
        return 'v4l2'
    if re.match(r'^[a-zA-Z][a-zA-Z0-9+.-]*://', source):
        return 'stream'
    if pathlib.Path(source).is_dir():
        return 'folder'
    return 'video'


class VideoCaptureCamera:
    """A V4L2 device, stream URL or video file, through ``cv2.VideoCapture``.

    Args:
        name: Camera name.
        source: Device path or index, URL, or file path.
        live: Whether frames are stamped with the clock (devices, streams) or media time.
        fps: Requested rate (live) or the rate of media time (files); 0 for the source's own.
        width: Requested width of a live source, px; 0 for the default.
        height: Requested height of a live source, px; 0 for the default.
        clock: Time source of live stamps, ns.
        latency_s: Subtracted from live stamps: exposure to delivery of a frame, s.
        open_timeout_s: Stream URLs: longest wait for the stream to open, s.
        read_timeout_s: Stream URLs: longest wait for a frame, s.

    """

    def __init__(self, name: str, source: str, live: bool, fps: float = 0.0, width: int = 0,
                 height: int = 0, clock: Clock = time.time_ns, latency_s: float = 0.0,
                 open_timeout_s: float = STREAM_OPEN_TIMEOUT_S,
                 read_timeout_s: float = STREAM_READ_TIMEOUT_S) -> None:
        self.name = name
        self._timeouts_ms = [cv2.CAP_PROP_OPEN_TIMEOUT_MSEC, int(open_timeout_s * 1000),
                             cv2.CAP_PROP_READ_TIMEOUT_MSEC, int(read_timeout_s * 1000)]
        self.source = source
        self.live = live
        self._fps = fps
        self._size = (width, height)
        self._clock = clock
        self._latency_ns = int(round(latency_s * 1e9))
        self._capture: cv2.VideoCapture | None = None
        self._index = 0
        self._media_fps = 30.0

    def start(self) -> None:
        """Open the device, stream or file."""
        self.stop()
        if re.fullmatch(r'\d+', self.source):
            capture = cv2.VideoCapture(int(self.source), cv2.CAP_V4L2)
        elif self.source.startswith('/dev/video'):
            capture = cv2.VideoCapture(self.source, cv2.CAP_V4L2)
        elif self.live:
            capture = cv2.VideoCapture(self.source, cv2.CAP_ANY, self._timeouts_ms)
        else:
            if not pathlib.Path(self.source).is_file():
                raise CameraError(f'camera {self.name}: no such video file {self.source}')
            capture = cv2.VideoCapture(self.source)
        if not capture.isOpened():
            capture.release()
            raise CameraError(f'camera {self.name}: cannot open {self.source}')
        if self.live:
            width, height = self._size
            if width > 0 and height > 0:
                capture.set(cv2.CAP_PROP_FRAME_WIDTH, width)
                capture.set(cv2.CAP_PROP_FRAME_HEIGHT, height)
            if self._fps > 0:
                capture.set(cv2.CAP_PROP_FPS, self._fps)
        own_fps = float(capture.get(cv2.CAP_PROP_FPS) or 0.0)
        self._media_fps = self._fps if self._fps > 0 else (own_fps if own_fps > 0 else 30.0)
        self._capture = capture
        self._index = 0

    def read(self) -> CameraFrame | None:
        """Grab and decode the next frame."""
        if self._capture is None:
            raise CameraError(f'camera {self.name}: not open')
        ok, image = self._capture.read()
        stamp = self._clock() - self._latency_ns
        if not ok or image is None:
            if self.live:
                raise CameraError(f'camera {self.name}: {self.source} stopped delivering frames')
            return None
        if not self.live:
            stamp = int(round(self._index * 1e9 / self._media_fps))
        frame = CameraFrame(camera=self.name, image=image, stamp_ns=stamp, index=self._index)
        self._index += 1
        return frame

    def stop(self) -> None:
        """Release the capture."""
        if self._capture is not None:
            self._capture.release()
            self._capture = None

    def cancel(self) -> None:
        """Nothing to do: OpenCV bounds every read (see the module docstring)."""


class ImageFolderCamera:
    """The images of a folder, sorted by file name, at a fixed media rate (finite).

    Args:
        name: Camera name.
        folder: Directory of images.
        fps: Media rate, frames per second.

    """

    live = False

    def __init__(self, name: str, folder: str, fps: float = 30.0) -> None:
        self.name = name
        self.source = folder
        self._fps = fps if fps > 0 else 30.0
        self._files: list[pathlib.Path] = []
        self._index = 0

    def start(self) -> None:
        """List the folder's images."""
        folder = pathlib.Path(self.source)
        if not folder.is_dir():
            raise CameraError(f'camera {self.name}: no such folder {folder}')
        self._files = sorted(p for p in folder.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES)
        if not self._files:
            raise CameraError(f'camera {self.name}: no images ({", ".join(IMAGE_SUFFIXES)}) '
                              f'in {folder}')
        self._index = 0

    def read(self) -> CameraFrame | None:
        """Read the next image; CameraError names an unreadable file (the next read goes on)."""
        if self._index >= len(self._files):
            return None
        path = self._files[self._index]
        index = self._index
        self._index += 1
        image = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
        if image is None:
            raise CameraError(f'camera {self.name}: cannot read image {path}')
        return CameraFrame(camera=self.name, image=image,
                           stamp_ns=int(round(index * 1e9 / self._fps)), index=index)

    def stop(self) -> None:
        """Nothing to release."""
        self._files = []

    def cancel(self) -> None:
        """Nothing to do: reading a file does not wait."""


class SyntheticCamera:
    """Renders the arena's reference tags and the robots last given to ``set_robots``.

    Frames are paced at ``fps`` (``read`` waits until the next frame is due) and stamped with
    the time of the robot poses when given (``set_robots(..., stamp_ns)``), else the clock.
    Stamped poses are rendered once: the next frame waits for newer poses, and after
    ``stale_timeout_s`` without any ``read`` raises CameraError (the poses' source is gone;
    re-rendering old poses would invent measurements).

    Args:
        name: Camera name.
        arena: The arena (reference tags, robot tags and offsets).
        view: The camera's pinhole view.
        effects: Image degradations.
        fps: Frame rate; 0 renders as fast as ``read`` is called.
        clock: Time source, ns.
        seed: Noise seed.
        stale_timeout_s: Longest wait for newer stamped poses, s.

    """

    live = True

    def __init__(self, name: str, arena: Arena, view: PinholeView, effects: Effects,
                 fps: float = 30.0, clock: Clock = time.time_ns, seed: int = 0,
                 stale_timeout_s: float = 1.0) -> None:
        self.name = name
        self.arena = arena
        self._renderer = SceneRenderer(view, arena.dictionary)
        self._effects = effects
        self._period_ns = int(1e9 / fps) if fps > 0 else 0
        self._clock = clock
        self._rng = np.random.default_rng(seed)
        self._lock = threading.Condition()
        self._stale_timeout_s = stale_timeout_s
        self._rendered_stamp: int | None = None
        self._robots: tuple[Sequence[int], Sequence[float], Sequence[float],
                            Sequence[float]] = ((), (), (), ())
        self._robots_stamp: int | None = None
        self._next_due = 0
        self._index = 0
        self._cancelled = False

    def set_robots(self, ids: Sequence[int], x: Sequence[float], y: Sequence[float],
                   theta: Sequence[float], stamp_ns: int | None = None) -> None:
        """Set the robot centres (m) and headings (rad) to render from now on, and their time."""
        with self._lock:
            self._robots = (list(ids), list(x), list(y), list(theta))
            self._robots_stamp = stamp_ns
            self._lock.notify_all()

    def start(self) -> None:
        """Start the frame clock."""
        self._next_due = self._clock()
        self._index = 0

    def read(self) -> CameraFrame:
        """Render the next frame once it is due; CameraError once cancelled."""
        now = self._clock()
        with self._lock:
            if self._period_ns and now < self._next_due:
                self._lock.wait_for(lambda: self._cancelled, timeout=(self._next_due - now) / 1e9)
            self._raise_if_cancelled()
        self._next_due = max(self._next_due + self._period_ns, self._clock())
        with self._lock:
            fresh = self._lock.wait_for(
                lambda: self._cancelled or self._robots_stamp is None
                or self._robots_stamp != self._rendered_stamp,
                timeout=self._stale_timeout_s)
            self._raise_if_cancelled()
            if not fresh:
                raise CameraError(f'camera {self.name}: no new robot poses (ground_truth) for '
                                  f'{self._stale_timeout_s:.1f} s')
            ids, x, y, theta = self._robots
            stamp = self._robots_stamp
            self._rendered_stamp = stamp
        tags = reference_poses(self.arena) + robot_tag_poses(self.arena, ids, x, y, theta)
        image = self._renderer.render(tags, self._effects, self._rng)
        frame = CameraFrame(camera=self.name, image=image,
                            stamp_ns=self._clock() if stamp is None else stamp,
                            index=self._index)
        self._index += 1
        return frame

    def _raise_if_cancelled(self) -> None:
        if self._cancelled:
            raise CameraError(f'camera {self.name}: cancelled')

    def stop(self) -> None:
        """Nothing to release."""

    def cancel(self) -> None:
        """End the current and every later wait for a due frame or newer poses."""
        with self._lock:
            self._cancelled = True
            self._lock.notify_all()


class RetryingCamera:
    """A camera that is reopened after a failure, at most once per ``retry_s``.

    ``read`` raises CameraError while the source is down (naming it and the last error), so
    the caller keeps serving the other cameras and reports; it never blocks on a dead source.
    """

    def __init__(self, camera: Camera, retry_s: float = 2.0,
                 monotonic: Callable[[], float] = time.monotonic) -> None:
        self.camera = camera
        self.name = camera.name
        self.live = camera.live
        self._retry_s = retry_s
        self._monotonic = monotonic
        self._open = False
        self._next_attempt = 0.0
        self.failures = 0
        self.last_error: str | None = None

    def start(self) -> None:
        """Try to open now (CameraError if it fails; ``read`` retries later)."""
        self._next_attempt = self._monotonic() + self._retry_s
        try:
            self.camera.start()
        except CameraError as error:
            self._fail(error)
            raise
        self._open = True
        self.last_error = None

    def _fail(self, error: CameraError) -> None:
        self.failures += 1
        self.last_error = str(error)
        self._open = False
        self.camera.stop()

    def seconds_to_retry(self) -> float:
        """Return the time until the next reopen attempt, s (0 when open or due)."""
        return 0.0 if self._open else max(self._next_attempt - self._monotonic(), 0.0)

    def read(self) -> CameraFrame | None:
        """Return the next frame; reopen the source when the retry time has come."""
        if not self._open:
            if self._monotonic() < self._next_attempt:
                raise CameraError(f'{self.last_error}; retrying in '
                                  f'{self.seconds_to_retry():.1f} s')
            self.start()
        try:
            return self.camera.read()
        except CameraError as error:
            self._fail(error)
            self._next_attempt = self._monotonic() + self._retry_s
            raise

    def stop(self) -> None:
        """Close the source."""
        self._open = False
        self.camera.stop()

    def cancel(self) -> None:
        """End a wait of the camera's ``read`` (thread-safe)."""
        self.camera.cancel()


def open_source(name: str, source: str, fps: float = 0.0, width: int = 0, height: int = 0,
                clock: Clock = time.time_ns, latency_s: float = 0.0) -> Camera:
    """Build (not open) the camera for a device, URL, file or folder source string."""
    kind = camera_kind(source)
    if kind == 'synthetic':
        raise CameraError(f'camera {name}: a synthetic camera needs an arena and a view; '
                          'build SyntheticCamera directly')
    if kind == 'folder':
        return ImageFolderCamera(name, source, fps if fps > 0 else 30.0)
    return VideoCaptureCamera(name, source, live=kind in ('v4l2', 'stream'), fps=fps,
                              width=width, height=height, clock=clock, latency_s=latency_s)
