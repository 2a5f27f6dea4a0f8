"""The fusion window (which frames make a step, drops) and the tracking thread."""

from __future__ import annotations

import threading
import time

import numpy as np
from overhead_tracker.fusion_window import DELIVERING_S, FusionWindow, Periodic, StepThread
from overhead_tracker.pipeline import CameraFrame
from swarm_testing.waiting import wait_for

# Deadlines that only catch hangs (the machine is shared and loaded).
HANG_S = 10.0
# A window so long that a take which waited for it would show as a hang.
LONG_WINDOW_S = 60.0


def frame(camera, stamp):
    return CameraFrame(camera, np.zeros((2, 2), np.uint8), stamp)


def stamps(frames):
    return sorted((f.camera, f.stamp_ns) for f in frames)


def test_one_frame_of_each_camera_makes_a_step_at_once():
    window = FusionWindow(['a', 'b'])
    window.put(frame('a', 1))
    window.put(frame('b', 2))
    started = time.monotonic()
    assert stamps(window.take(LONG_WINDOW_S)) == [('a', 1), ('b', 2)]
    assert time.monotonic() - started < LONG_WINDOW_S / 2      # did not wait for the window


def test_the_step_waits_for_the_other_delivering_camera_up_to_the_window():
    window = FusionWindow(['a', 'b'], monotonic=lambda: 100.0)    # both always delivering
    window.put(frame('b', 1))
    assert stamps(window.take(0.0)) == [('b', 1)]
    window.put(frame('a', 2))
    # b delivers, so a step waits for it; with no window it goes without it.
    assert stamps(window.take(0.0)) == [('a', 2)]
    window.put(frame('a', 3))
    taken: list[list[CameraFrame]] = []
    taker = threading.Thread(target=lambda: taken.append(window.take(LONG_WINDOW_S)))
    taker.start()
    window.put(frame('b', 4))
    taker.join(HANG_S)
    assert not taker.is_alive(), 'the step did not start when the last camera delivered'
    assert stamps(taken[0]) == [('a', 3), ('b', 4)]


def test_a_camera_that_stopped_delivering_is_not_waited_for():
    now = [100.0]
    window = FusionWindow(['a', 'b'], monotonic=lambda: now[0])
    window.put(frame('b', 1))
    assert window.take(0.0)
    now[0] += DELIVERING_S + 0.01               # b silent since
    window.put(frame('a', 2))
    started = time.monotonic()
    assert stamps(window.take(LONG_WINDOW_S)) == [('a', 2)]
    assert time.monotonic() - started < LONG_WINDOW_S / 2


def test_a_frame_replaced_before_its_step_is_counted_as_dropped():
    window = FusionWindow(['a', 'b'])
    assert window.put(frame('a', 1)) is False
    assert window.put(frame('a', 2)) is True
    assert window.dropped() == {'a': 1, 'b': 0}
    assert stamps(window.take(0.0)) == [('a', 2)]
    assert window.put(frame('a', 3)) is False
    assert window.dropped() == {'a': 1, 'b': 0}


def test_no_frame_gives_an_empty_step_and_closing_ends_a_wait():
    window = FusionWindow(['a'])
    assert window.take(0.0, idle_s=0.01) == []
    taken: list[list[CameraFrame]] = []
    taker = threading.Thread(target=lambda: taken.append(window.take(0.0, idle_s=60.0)))
    taker.start()
    window.close()
    taker.join(HANG_S)
    assert not taker.is_alive() and taken == [[]]
    window.put(frame('a', 1))
    assert window.closed and window.take(0.0) == []


def test_the_tracking_thread_steps_on_each_window_and_starts_only_when_told():
    window = FusionWindow(['a'])
    steps: list[list[int]] = []
    failures: list[BaseException] = []
    thread = StepThread(window, lambda frames: steps.append([f.stamp_ns for f in frames]),
                        lambda: 0.0, failures.append)
    window.put(frame('a', 1))
    assert 'tracking' not in [t.name for t in threading.enumerate()]
    thread.start()
    wait_for(lambda: steps == [[1]], HANG_S, 'the first step')
    window.put(frame('a', 2))
    wait_for(lambda: steps == [[1], [2]], HANG_S, 'the second step')
    thread.request_stop()
    assert thread.join(HANG_S)
    assert failures == []


def test_a_failing_step_is_reported_and_ends_the_thread():
    window = FusionWindow(['a'])
    failures: list[BaseException] = []

    def step(frames):
        raise ZeroDivisionError('a bug')

    thread = StepThread(window, step, lambda: 0.0, failures.append)
    thread.start()
    window.put(frame('a', 1))
    assert thread.join(HANG_S)
    assert [str(f) for f in failures] == ['a bug']


def test_a_periodic_job_is_due_once_per_period_and_never_with_period_zero():
    now = [0.0]
    periodic = Periodic(lambda: now[0])
    assert not periodic.due(10.0)
    now[0] = 9.9
    assert not periodic.due(10.0) and not periodic.due(0.0)
    now[0] = 10.0
    assert periodic.due(10.0)
    assert not periodic.due(10.0)
    now[0] = 25.0
    assert not periodic.due(0.0) and periodic.due(10.0)
