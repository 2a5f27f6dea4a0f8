"""Capture: from a camera's settings to its frames in the fusion window, one thread per camera.

Pure module (threads, no rclpy). ``build_camera`` makes the camera a ``CameraSettings`` names;
a ``CaptureThread`` reads it, reopens it after failures (``RetryingCamera``), moves the media
time of files and folders onto the clock and paces them in real time, and hands every frame
to the fusion window, reporting what happens through ``CaptureEvents``. The thread owns its
camera: it opens, reads and releases it; other threads only ``request_stop``.

Nothing starts in a constructor: the owner builds every piece of state first and calls
``start`` last (``workers.Worker``).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, replace
import threading
from typing import Protocol

from overhead_tracker.arena import Arena
from overhead_tracker.cameras import (Camera, camera_kind, Clock, open_source, RetryingCamera,
                                      SyntheticCamera)
from overhead_tracker.errors import CameraError
from overhead_tracker.pipeline import CameraFrame
from overhead_tracker.synthetic import Effects, overhead_view
from overhead_tracker.workers import Worker

# Longest wait of a capture thread for a failed camera's retry before it looks at its stop
# request again, s.
RETRY_POLL_S = 0.5


@dataclass(frozen=True)
class CameraSettings:
    """One camera's settings (the node's ``camera.<name>.*`` parameters).

    Attributes:
        source: V4L2 device, stream URL, video file, image folder, or ``synthetic``.
        fps: Requested rate (live), media rate (files, folders), render rate (synthetic); 0:
            as the source gives.
        width: Requested or rendered width, px (0: as the source gives; synthetic: 1280).
        height: Requested or rendered height, px (0: as the source gives; synthetic: 720).
        loop: Restart a video file or folder at its end.
        latency_s: Live sources: exposure-to-delivery latency subtracted from the stamps, s.
        region: Synthetic view: floor region (x0, y0, x1, y1) it fits, m; x1 <= x0: the whole
            arena.
        tilt_deg: Synthetic view: tilt of the camera, deg.
        blur_sigma_px: Synthetic view: blur, px.
        noise_sigma: Synthetic view: noise, grey levels.
        seed: Synthetic view: noise seed.

    """

    source: str = '/dev/video0'
    fps: float = 30.0
    width: int = 1280
    height: int = 720
    loop: bool = False
    latency_s: float = 0.0
    region: tuple[float, ...] = (0.0, 0.0, 0.0, 0.0)
    tilt_deg: float = 0.0
    blur_sigma_px: float = 0.8
    noise_sigma: float = 2.0
    seed: int = 0


def build_camera(name: str, settings: CameraSettings, arena: Arena, clock: Clock) -> Camera:
    """Build (not open) the camera ``settings`` describe; CameraError if it cannot be."""
    if camera_kind(settings.source) != 'synthetic':
        return open_source(name, settings.source, fps=settings.fps, width=settings.width,
                           height=settings.height, clock=clock, latency_s=settings.latency_s)
    region = list(settings.region)
    if len(region) != 4:
        raise CameraError(f'camera {name}: synthetic.region needs 4 values x0 y0 x1 y1, got '
                          f'{region}')
    view = overhead_view(settings.width or 1280, settings.height or 720, arena.size_m,
                         tilt_deg=settings.tilt_deg,
                         region=region if region[2] > region[0] else None)
    return SyntheticCamera(
        name, arena, view,
        Effects(blur_sigma_px=settings.blur_sigma_px, noise_sigma=settings.noise_sigma),
        fps=settings.fps, clock=clock, seed=settings.seed)


class CaptureEvents(Protocol):
    """What a capture thread reports (called from that thread)."""

    def camera_problem(self, camera: str, problem: str | None) -> None:
        """Report the camera's current failure, or None when it delivers frames again."""

    def source_ended(self, camera: str) -> None:
        """Report the end of a finite source (restarted if the camera loops)."""

    def frames_dropped(self, dropped: dict[str, int]) -> None:
        """Report frames replaced before they were processed, per camera, in total."""


class MediaPacer:
    """Moves a finite source's media time onto a clock and says how long to wait for a frame.

    The first frame after ``restart`` is due now; frame stamps keep their spacing after it.
    """

    def __init__(self, clock: Clock) -> None:
        self._clock = clock
        self._offset_ns: int | None = None

    def restart(self) -> None:
        """Make the next frame due now (the source started again)."""
        self._offset_ns = None

    def due(self, media_stamp_ns: int) -> int:
        """Return the clock time, ns, when the frame of media time ``media_stamp_ns`` is due."""
        if self._offset_ns is None:
            self._offset_ns = self._clock() - media_stamp_ns
        return self._offset_ns + media_stamp_ns

    def wait_s(self, due_ns: int) -> float:
        """Return the time left until ``due_ns``, s (0 when due)."""
        return max(due_ns - self._clock(), 0) / 1e9


class CaptureThread(Worker):
    """One camera's capture thread (``capture-<camera>``): frames to ``deliver`` until stopped.

    The thread also ends at the end of a finite source that does not loop.

    Args:
        camera: The camera, reopened after failures.
        deliver: Takes each frame; returns True when it replaced a frame not yet processed
            (a dropped frame), as ``FusionWindow.put`` does.
        dropped: Total dropped frames per camera, reported with ``frames_dropped``.
        events: Where problems, recoveries, ends of sources and drops are reported.
        clock: The clock live stamps use, ns (files and folders are paced on it).
        loop: Restart a finite source at its end (else the thread ends there).

    """

    def __init__(self, camera: RetryingCamera, deliver: Callable[[CameraFrame], bool],
                 dropped: Callable[[], dict[str, int]], events: CaptureEvents, clock: Clock,
                 loop: bool = False) -> None:
        super().__init__(f'capture-{camera.name}')
        self.camera_name = camera.name
        self._camera = camera
        self._deliver = deliver
        self._dropped = dropped
        self._events = events
        self._loop = loop
        self._pacer = MediaPacer(clock)
        self._stop = threading.Event()

    def request_stop(self) -> None:
        """Ask the thread to end, cancelling a wait of its camera (thread-safe)."""
        self._stop.set()
        self._camera.cancel()

    def _run(self) -> None:
        try:
            while not self._stop.is_set() and self._capture_one():
                pass
        finally:
            self._camera.stop()

    def _capture_one(self) -> bool:
        """Read, pace and deliver one frame; return False when the thread should end."""
        camera = self._camera
        waiting = camera.seconds_to_retry()
        if waiting > 0:
            self._stop.wait(min(waiting, RETRY_POLL_S))
            return True
        try:
            frame = camera.read()
        except CameraError as error:
            if not self._stop.is_set():
                self._events.camera_problem(self.camera_name, str(error))
            return True
        if frame is None:
            self._events.source_ended(self.camera_name)
            camera.stop()
            self._pacer.restart()
            return self._loop
        self._events.camera_problem(self.camera_name, None)
        if not camera.live:
            due = self._pacer.due(frame.stamp_ns)
            if self._stop.wait(self._pacer.wait_s(due)):
                return False
            frame = replace(frame, stamp_ns=due)
        if self._deliver(frame):
            self._events.frames_dropped(self._dropped())
        return True
