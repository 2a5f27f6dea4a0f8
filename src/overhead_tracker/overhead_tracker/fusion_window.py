"""The fusion window and the tracking thread: when a fusion step runs, and on which frames.

Pure module (threads, no rclpy). Capture threads ``put`` each camera's newest frame into the
``FusionWindow``; a frame replaced before it was taken is a dropped frame (tracking slower
than the cameras), counted per camera. The ``StepThread`` takes the frames of one window at a
time: once the first frame arrives it waits up to ``window_s`` for the frames of the other
cameras that are delivering (a camera that sent nothing for ``DELIVERING_S`` is not waited
for), then runs one step on them. ``Periodic`` says when a periodic job (recalibration) is
due.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
import threading
import time

from overhead_tracker.pipeline import CameraFrame
from overhead_tracker.workers import Worker

# A camera whose last frame arrived longer ago than this is not waited for, s.
DELIVERING_S = 0.5
# Longest wait of the tracking thread for a first frame before it looks at its stop request
# and the window length again, s.
IDLE_POLL_S = 0.2


class FusionWindow:
    """The newest frame of each camera, waiting for the next fusion step.

    Args:
        cameras: Names of the cameras (drops are counted for these).
        monotonic: Clock of the arrival times, s.

    """

    def __init__(self, cameras: Sequence[str],
                 monotonic: Callable[[], float] = time.monotonic) -> None:
        self._monotonic = monotonic
        self._ready = threading.Condition()
        self._pending: dict[str, CameraFrame] = {}
        self._last_arrival: dict[str, float] = {}
        self._dropped: dict[str, int] = dict.fromkeys(cameras, 0)
        self._closed = False

    @property
    def closed(self) -> bool:
        """Whether ``close`` was called."""
        return self._closed

    def put(self, frame: CameraFrame) -> bool:
        """Keep ``frame`` as its camera's newest; return True if it replaced an untaken one."""
        with self._ready:
            replaced = frame.camera in self._pending
            if replaced:
                self._dropped[frame.camera] = self._dropped.get(frame.camera, 0) + 1
            self._pending[frame.camera] = frame
            self._last_arrival[frame.camera] = self._monotonic()
            self._ready.notify_all()
            return replaced

    def dropped(self) -> dict[str, int]:
        """Return the frames dropped so far per camera."""
        with self._ready:
            return dict(self._dropped)

    def take(self, window_s: float, idle_s: float = IDLE_POLL_S) -> list[CameraFrame]:
        """Return the frames of the next fusion step, at most one per camera.

        Waits up to ``idle_s`` for a first frame (returns [] if none came, or once closed),
        then up to ``window_s`` for one frame of every camera that is delivering.
        """
        with self._ready:
            if not self._ready.wait_for(lambda: bool(self._pending) or self._closed,
                                        timeout=idle_s):
                return []
            recent = self._monotonic() - DELIVERING_S
            expected = sum(1 for t in self._last_arrival.values() if t > recent)
            self._ready.wait_for(lambda: len(self._pending) >= expected or self._closed,
                                 timeout=window_s)
            if self._closed:
                return []
            frames = list(self._pending.values())
            self._pending.clear()
            return frames

    def close(self) -> None:
        """End every wait in ``take`` now; later calls return []."""
        with self._ready:
            self._closed = True
            self._ready.notify_all()


class StepThread(Worker):
    """The tracking thread (``tracking``): one ``step`` per fusion window until stopped.

    Args:
        window: Where the frames come from.
        step: Runs one fusion step on the frames of one window.
        window_s: The current fusion window length, s (read before each window).
        on_failure: Called with the exception if ``step`` raises; then the thread ends (the
            callback reports it: the thread does not raise it again).

    """

    def __init__(self, window: FusionWindow, step: Callable[[list[CameraFrame]], None],
                 window_s: Callable[[], float],
                 on_failure: Callable[[Exception], None]) -> None:
        super().__init__('tracking')
        self._window = window
        self._step = step
        self._window_s = window_s
        self._on_failure = on_failure

    def request_stop(self) -> None:
        """Close the window: the thread ends after the step it may be running."""
        self._window.close()

    def _run(self) -> None:
        try:
            while not self._window.closed:
                frames = self._window.take(self._window_s())
                if frames:
                    self._step(frames)
        except Exception as error:
            # A bug: the thread ends, and on_failure makes that loud.
            self._on_failure(error)


class Periodic:
    """A job due every ``period_s`` (0 or less: never), counted from construction."""

    def __init__(self, monotonic: Callable[[], float] = time.monotonic) -> None:
        self._monotonic = monotonic
        self._last = monotonic()

    def due(self, period_s: float) -> bool:
        """Return True (and restart the period) when the job is due now."""
        now = self._monotonic()
        if period_s <= 0 or now - self._last < period_s:
            return False
        self._last = now
        return True
