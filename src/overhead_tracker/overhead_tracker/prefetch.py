"""A camera read ahead on a second thread: frames decoded while the previous one is tracked.

Pure module. ``PrefetchingCamera`` wraps a finite camera (video file, image folder) whose
``read`` decodes a frame; a reader thread reads it into a bounded queue, in order, so that
decoding (PNG, JPEG, video; OpenCV releases the GIL) overlaps detection. A read error is
queued in its place and raised by ``read`` in order, with the camera's message (which names
the file); the reader goes on with the next frame, as the wrapped camera does.
"""

from __future__ import annotations

import queue
import threading
from typing import cast

from overhead_tracker.cameras import Camera
from overhead_tracker.errors import CameraError
from overhead_tracker.pipeline import CameraFrame

_END = object()


class PrefetchingCamera:
    """Read a camera ahead on a thread, at most ``depth`` frames (see the module docstring).

    Args:
        camera: The camera read ahead (not started).
        depth: Frames decoded ahead at most (the queue's bound).

    """

    def __init__(self, camera: Camera, depth: int = 4) -> None:
        if depth < 1:
            raise CameraError(f'camera {camera.name}: read-ahead depth must be >= 1, '
                              f'got {depth}')
        self.name = camera.name
        self.live = camera.live
        self._camera = camera
        self._queue: queue.Queue[object] = queue.Queue(maxsize=depth)
        self._stopping = threading.Event()
        self._thread: threading.Thread | None = None
        self._ended = False

    def start(self) -> None:
        """Start the wrapped camera (its errors raised here), then the reader thread, last."""
        self._camera.start()
        self._thread = threading.Thread(target=self._read_ahead,
                                        name=f'prefetch-{self.name}', daemon=True)
        self._thread.start()

    def _put(self, item: object) -> bool:
        """Queue an item unless stopping; return False once stopping."""
        while not self._stopping.is_set():
            try:
                self._queue.put(item, timeout=0.1)
                return True
            except queue.Full:
                continue
        return False

    def _read_ahead(self) -> None:
        try:
            while not self._stopping.is_set():
                try:
                    frame: object = self._camera.read()
                except CameraError as error:
                    frame = error
                if frame is None:
                    self._put(_END)
                    return
                if not self._put(frame):
                    return
        except BaseException as error:  # A bug in a camera: handed to the reader, who raises it.
            self._put(error)

    def read(self) -> CameraFrame | None:
        """Return the next frame in order, None at the end; raise a read error in its place."""
        if self._ended or self._thread is None:
            return None
        item = self._next_item()
        if item is _END:
            self._ended = True
            return None
        if isinstance(item, BaseException):
            raise item
        return cast(CameraFrame, item)

    def _next_item(self) -> object:
        """Wait for the next queued item; never longer than the reader thread lives."""
        while True:
            try:
                return self._queue.get(timeout=0.1)
            except queue.Empty:
                thread = self._thread
                if self._stopping.is_set() or thread is None:
                    return _END
                if not thread.is_alive() and self._queue.empty():
                    raise CameraError(f'camera {self.name}: its read-ahead thread ended '
                                      'without an end of stream') from None

    def stop(self) -> None:
        """Stop the reader thread (it ends within one read and 0.1 s) and the camera."""
        self._stopping.set()
        thread, self._thread = self._thread, None
        if thread is not None:
            thread.join(timeout=5.0)
        self._camera.stop()

    def cancel(self) -> None:
        """Cancel a read of the wrapped camera that waits."""
        self._stopping.set()
        self._camera.cancel()
