"""Launch-free node tests: an isolated rclpy context, an executor, bounded spinning.

Every wait is a condition with a deadline; nothing here sleeps for a fixed time.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator, Sequence
import contextlib
import threading
import time

import rclpy
from rclpy.context import Context
from rclpy.executors import Executor, SingleThreadedExecutor

# DDS discovery takes about 2 s here; a wait that involves discovery should allow several.
DISCOVERY_TIMEOUT_S = 15.0


@contextlib.contextmanager
def ros_context(domain_id: int) -> Iterator[Context]:
    """Yield a fresh, initialised rclpy context on ``domain_id``; shut it down afterwards.

    Take ``domain_id`` from the ``ros_domain`` fixture (or a ``DomainLease``), never by hand.
    """
    context = Context()
    rclpy.init(context=context, domain_id=domain_id)
    try:
        yield context
    finally:
        context.try_shutdown()


@contextlib.contextmanager
def executor_for(context: Context) -> Iterator[SingleThreadedExecutor]:
    """Yield a single-threaded executor bound to ``context``; shut it down afterwards."""
    executor = SingleThreadedExecutor(context=context)
    try:
        yield executor
    finally:
        executor.shutdown()


@contextlib.contextmanager
def spinning(executor: Executor, join_timeout_s: float = 5.0) -> Iterator[Executor]:
    """Spin ``executor`` on a thread of its own, as a node runs in production; stop on exit.

    For a node under test whose timers and subscriptions must keep pace while the test
    thread spins the probe (``spin_until`` with the probe's executor only): one thread
    taking turns at one callback per executor falls behind a busy node on a loaded host.
    The executor is shut down (its ``spin`` returns) and the thread joined on exit; an
    exception a callback raised on that thread is raised there (RuntimeError), unless the
    body raised first.
    """
    failures: list[BaseException] = []

    def spin() -> None:
        try:
            executor.spin()
        except BaseException as error:  # a callback's exception: re-raised in the test
            failures.append(error)

    thread = threading.Thread(target=spin, name='spinning', daemon=True)
    thread.start()
    clean = False
    try:
        yield executor
        clean = True
    finally:
        executor.shutdown(timeout_sec=join_timeout_s)
        thread.join(join_timeout_s)
        # Never hide the body's own exception behind these.
        if clean and thread.is_alive():
            raise TimeoutError(f'the executor thread did not stop within {join_timeout_s} s')
        if clean and failures:
            raise RuntimeError(f'the spinning node raised: {failures[0]!r}') from failures[0]


def spin_until(executors: Executor | Sequence[Executor], condition: Callable[[], bool],
               timeout_s: float, what: str, every: Callable[[], None] | None = None) -> None:
    """Spin until ``condition()`` holds; raise TimeoutError naming ``what`` at the deadline.

    Args:
        executors: One executor, or several (e.g. one per context) spun in turn.
        condition: Checked before every round of spinning.
        timeout_s: The deadline, s from now.
        what: What is awaited, for the error message.
        every: Called after every round (e.g. to publish again), if given.

    """
    group = [executors] if isinstance(executors, Executor) else list(executors)
    # Each executor may block for its share of a short round, so one slow graph cannot
    # starve the others.
    slice_s = 0.05 / len(group)
    deadline = time.monotonic() + timeout_s
    while not condition():
        remaining = deadline - time.monotonic()
        if remaining <= 0:
            raise TimeoutError(f'timed out after {timeout_s:.1f} s waiting for {what}')
        for executor in group:
            executor.spin_once(timeout_sec=min(slice_s, remaining))
        if every is not None:
            every()
