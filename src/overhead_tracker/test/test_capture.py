"""Capture threads: start last, delivery, pacing of files, failures, drops, bounded stops."""

from __future__ import annotations

import threading
import time

from arenas import make_arena
import numpy as np
from overhead_tracker.cameras import ImageFolderCamera, RetryingCamera, SyntheticCamera
from overhead_tracker.capture import build_camera, CameraSettings, CaptureThread, MediaPacer
from overhead_tracker.errors import CameraError
from overhead_tracker.pipeline import CameraFrame
from overhead_tracker.synthetic import Effects, overhead_view
from overhead_tracker.workers import stop_all
import pytest
from swarm_testing.waiting import wait_for

# Deadlines that only catch hangs (the machine is shared and loaded).
HANG_S = 10.0


class Events:
    """Records what a capture thread reports."""

    def __init__(self):
        self.problems: list[tuple[str, str | None]] = []
        self.ended: list[str] = []
        self.drops: list[dict[str, int]] = []

    def camera_problem(self, camera, problem):
        self.problems.append((camera, problem))

    def source_ended(self, camera):
        self.ended.append(camera)

    def frames_dropped(self, dropped):
        self.drops.append(dropped)


class InstantCamera:
    """A live camera that has a frame ready the moment it is built, at every read."""

    live = True

    def __init__(self, name='cam', limit=None):
        self.name = name
        self.limit = limit
        self.reads = 0
        self.starts = 0
        self.stops = 0
        self.readers: set[str] = set()

    def start(self):
        self.starts += 1

    def read(self):
        self.readers.add(threading.current_thread().name)
        if self.limit is not None and self.reads >= self.limit:
            raise CameraError(f'camera {self.name}: no more frames')
        self.reads += 1
        return CameraFrame(self.name, np.zeros((2, 2), np.uint8), self.reads, self.reads)

    def stop(self):
        self.stops += 1

    def cancel(self):
        pass


class FiniteCamera(InstantCamera):
    """A file-like source: ``count`` frames in media time at 20 fps, then its end."""

    live = False

    def __init__(self, count, name='file'):
        super().__init__(name)
        self.count = count

    def start(self):
        super().start()
        self.index = 0

    def read(self):
        if self.index >= self.count:
            return None
        frame = CameraFrame(self.name, np.zeros((2, 2), np.uint8), self.index * 50_000_000,
                            self.index)
        self.index += 1
        return frame


class BlockingCamera(InstantCamera):
    """A camera whose read waits until it is cancelled (a source that never delivers)."""

    def __init__(self):
        super().__init__('stuck')
        self.cancelled = threading.Event()
        self.waiting = threading.Event()

    def read(self):
        self.waiting.set()
        self.cancelled.wait(timeout=60.0)
        raise CameraError('camera stuck: cancelled')

    def cancel(self):
        self.cancelled.set()


def capture_threads():
    return [t for t in threading.enumerate() if t.name.startswith('capture-')]


def test_media_time_is_moved_onto_the_clock_with_its_spacing():
    now = [1_000_000_000]
    pacer = MediaPacer(lambda: now[0])
    assert pacer.due(0) == 1_000_000_000
    assert pacer.due(50_000_000) == 1_050_000_000
    assert pacer.wait_s(1_050_000_000) == pytest.approx(0.05)
    now[0] = 2_000_000_000
    assert pacer.wait_s(1_050_000_000) == 0.0          # late: due at once
    pacer.restart()                                   # the file starts again: due now
    assert pacer.due(0) == 2_000_000_000


def test_a_camera_delivering_from_the_moment_it_is_built_reaches_a_fully_built_owner():
    camera = InstantCamera()
    events = Events()

    class Owner:
        """Builds its capture thread first and the state the deliveries touch after it."""

        def __init__(self):
            self.capture = CaptureThread(RetryingCamera(camera, 0.05), self.deliver,
                                         lambda: {'cam': 0}, events, time.time_ns)
            # Nothing runs yet: the constructor neither opened nor read the camera.
            assert camera.starts == 0 and camera.reads == 0 and not capture_threads()
            self.frames: list[CameraFrame] = []
            self.capture.start()

        def deliver(self, frame):
            self.frames.append(frame)     # AttributeError if the thread ran before __init__
            return False

    owner = Owner()
    try:
        wait_for(lambda: len(owner.frames) >= 20, HANG_S, '20 frames delivered')
    finally:
        assert stop_all([owner.capture], HANG_S) == []
    stamps = [f.stamp_ns for f in owner.frames]
    assert stamps == sorted(stamps) and stamps[0] == 1
    assert camera.readers == {'capture-cam'}
    assert camera.stops >= 1                      # the thread released its camera
    assert events.problems[0] == ('cam', None)    # delivering
    assert not capture_threads()


def test_a_finite_source_is_paced_on_the_clock_ends_and_is_released():
    camera = FiniteCamera(4)
    delivered: list[CameraFrame] = []
    events = Events()
    capture = CaptureThread(RetryingCamera(camera), lambda f: delivered.append(f) or False,
                            dict, events, time.monotonic_ns)
    started = time.monotonic_ns()
    capture.start()
    assert capture.join(HANG_S), 'the thread did not end at the end of its source'
    assert events.ended == ['file']
    steps = np.diff([f.stamp_ns for f in delivered])
    np.testing.assert_array_equal(steps, [50_000_000] * 3)
    # Paced in real time: the last frame was not delivered before it was due.
    assert time.monotonic_ns() >= delivered[-1].stamp_ns >= started + 150_000_000
    assert camera.stops >= 1


def test_a_looping_source_starts_again_due_at_once():
    camera = FiniteCamera(2)
    delivered: list[CameraFrame] = []
    capture = CaptureThread(RetryingCamera(camera, retry_s=0.05),
                            lambda f: delivered.append(f) or False, dict, Events(),
                            time.monotonic_ns, loop=True)
    capture.start()
    try:
        wait_for(lambda: len(delivered) >= 4, HANG_S, 'two passes of the source')
    finally:
        assert stop_all([capture], HANG_S) == []
    assert [f.index for f in delivered[:4]] == [0, 1, 0, 1]
    stamps = [f.stamp_ns for f in delivered[:4]]
    assert stamps == sorted(stamps)
    assert camera.starts >= 2


def test_failures_are_reported_and_the_camera_is_reopened_after_the_delay():
    camera = InstantCamera(limit=3)
    events = Events()
    delivered: list[CameraFrame] = []
    capture = CaptureThread(RetryingCamera(camera, retry_s=0.05),
                            lambda f: delivered.append(f) or False, dict, events,
                            time.time_ns)
    capture.start()
    try:
        wait_for(lambda: camera.starts >= 3, HANG_S, 'two reopen attempts')
    finally:
        assert stop_all([capture], HANG_S) == []
    assert len(delivered) == 3
    failures = [problem for _, problem in events.problems if problem]
    assert failures and all('no more frames' in problem for problem in failures)
    assert events.problems[:3] == [('cam', None)] * 3


def test_frames_replaced_before_processing_are_reported_with_the_totals():
    camera = InstantCamera(limit=2)
    events = Events()
    counts = {'cam': 0}

    def deliver(frame):
        counts['cam'] += 1
        return True                                     # every frame replaced one

    capture = CaptureThread(RetryingCamera(camera, retry_s=60.0), deliver, lambda: dict(counts),
                            events, time.time_ns)
    capture.start()
    try:
        wait_for(lambda: len(events.drops) >= 2, HANG_S, 'two drop reports')
    finally:
        assert stop_all([capture], HANG_S) == []
    assert events.drops[:2] == [{'cam': 1}, {'cam': 2}]


def test_a_read_that_waits_is_cancelled_by_the_stop_request():
    camera = BlockingCamera()
    events = Events()
    capture = CaptureThread(RetryingCamera(camera), lambda f: False, dict, events, time.time_ns)
    capture.start()
    assert camera.waiting.wait(HANG_S)
    assert stop_all([capture], HANG_S) == []
    assert camera.cancelled.is_set()
    assert events.problems == []            # a stop is not reported as a camera failure


class Stubborn:
    """A worker that ignores stop requests."""

    name = 'stubborn'

    def __init__(self):
        self.asked = False

    def request_stop(self):
        self.asked = True

    def join(self, timeout_s):
        time.sleep(min(max(timeout_s, 0.0), 0.2))
        return False


def test_stop_all_asks_every_worker_first_and_names_those_still_running():
    camera = BlockingCamera()
    capture = CaptureThread(RetryingCamera(camera), lambda f: False, dict, Events(),
                            time.time_ns)
    capture.start()
    assert camera.waiting.wait(HANG_S)
    stubborn = Stubborn()
    assert stop_all([stubborn, capture], 0.2) == ['stubborn']
    assert stubborn.asked and camera.cancelled.is_set()
    assert capture.join(HANG_S)


def test_a_thread_never_started_counts_as_stopped():
    capture = CaptureThread(RetryingCamera(InstantCamera()), lambda f: False, dict, Events(),
                            time.time_ns)
    assert stop_all([capture], 0.0) == []


def test_the_synthetic_camera_stops_waiting_when_cancelled():
    arena = make_arena(robots=1)
    view = overhead_view(320, 240, arena.size_m)
    # Waiting for newer poses (stamped poses are rendered once) for up to a minute.
    camera = SyntheticCamera('sim', arena, view, Effects(), fps=0.0, stale_timeout_s=60.0)
    camera.start()
    camera.set_robots([0], [0.5], [0.5], [0.0], stamp_ns=1)
    camera.read()
    outcome: list[BaseException] = []

    def read():
        try:
            camera.read()
        except CameraError as error:
            outcome.append(error)

    reader = threading.Thread(target=read)
    reader.start()
    camera.cancel()
    reader.join(HANG_S)
    assert not reader.is_alive() and 'cancelled' in str(outcome[0])
    # Pacing at 0.01 fps would wait 100 s for the next frame.
    slow = SyntheticCamera('slow', arena, view, Effects(), fps=0.01)
    slow.start()
    slow.read()
    slow.cancel()
    with pytest.raises(CameraError, match='cancelled'):
        slow.read()


def test_cameras_are_built_from_their_settings(tmp_path):
    arena = make_arena(robots=1)
    synthetic = build_camera('sim', CameraSettings(source='synthetic', width=640, height=0),
                             arena, time.time_ns)
    assert isinstance(synthetic, SyntheticCamera)
    synthetic.start()
    assert synthetic.read().image.shape == (720, 640)
    (tmp_path / 'frames').mkdir()
    folder = build_camera('top', CameraSettings(source=str(tmp_path / 'frames'), fps=0.0),
                          arena, time.time_ns)
    assert isinstance(folder, ImageFolderCamera) and not folder.live
    with pytest.raises(CameraError, match='synthetic.region needs 4 values'):
        build_camera('sim', CameraSettings(source='synthetic', region=(0.0, 1.0)), arena,
                     time.time_ns)
