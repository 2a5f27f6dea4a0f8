"""A raw subscription taken on its own thread, outside the executor.

On every wake-up, rclpy's executor rebuilds its wait set from all of the node's entities
(seven services, the timers, the subscription), then wraps the callback in a Task. At 50 Hz
that Python work runs cold. Here, one thread waits on the subscription and a stop guard
condition only, then takes and handles every message waiting (the gain is measured in
bench/RESULTS.md).

The thread waits with rclpy's own WaitSet binding, as ``rclpy.wait_for_message`` does; that
binding is internal to rclpy. The tests exercise this path against the installed rclpy. The
subscription belongs to the node, so the graph shows the node as the subscriber. A callback
group that never lets an executor run it keeps the subscription out of the executor's wait
set. Otherwise two threads would take from it.

An exception raised by the callback is handed to the executor: a guard condition's callback
re-raises it there, so ``spin`` fails exactly as it would for a failing executor callback.

The constructor subscribes but starts no thread: messages wait in the subscription's history
until ``start``, which the owner calls once everything the callback uses exists.
"""

from __future__ import annotations

import threading
from typing import Any, Callable

from rclpy.callback_groups import CallbackGroup
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
from rclpy.node import Node
from rclpy.qos import QoSProfile
from swarm_bridge.errors import IntakeError

RawCallback = Callable[[bytes, dict[str, Any]], None]


class _OnlyTheIntakeThread(CallbackGroup):
    """A callback group that no executor waits on or runs: the intake thread does."""

    def can_execute(self, entity: object) -> bool:
        """Never: the entity is the intake thread's."""
        return False

    def beginning_execution(self, entity: object) -> bool:
        """Never."""
        return False

    def ending_execution(self, entity: object) -> None:
        """Nothing began."""


class RawSubscriptionThread:
    """Deliver ``topic``'s serialized messages to ``callback(data, info)`` on a thread.

    ``info`` is the message info dict of rclpy (``source_timestamp``, ``received_timestamp``,
    ns). Call ``start`` once the callback may run, and ``stop`` before the node is destroyed.
    """

    def __init__(self, node: Node, msg_type: type, topic: str, qos: QoSProfile,
                 callback: RawCallback, thread_name: str) -> None:
        """Subscribe on ``node``; the thread starts with ``start``."""
        group = _OnlyTheIntakeThread()
        self.subscription = node.create_subscription(msg_type, topic, callback, qos, raw=True,
                                                     callback_group=group)
        self._wake = node.create_guard_condition(lambda: None, callback_group=group)
        self._failure: BaseException | None = None
        self._report = node.create_guard_condition(self._raise_failure)
        self._context = node.context
        self._callback = callback
        self._stopping = False
        self._thread = threading.Thread(target=self._run, name=thread_name, daemon=True)

    @property
    def thread(self) -> threading.Thread:
        """Return the intake thread; tests check where the callbacks run."""
        return self._thread

    def start(self) -> None:
        """Start taking messages (those already waiting first) on the thread."""
        self._thread.start()

    def stop(self, timeout_s: float = 5.0) -> bool:
        """Stop the thread (if started); return False if it did not end within ``timeout_s``."""
        self._stopping = True
        self._wake.trigger()
        if self._thread.ident is not None:
            self._thread.join(timeout_s)
        return not self._thread.is_alive()

    def _run(self) -> None:
        subscription, wake = self.subscription, self._wake
        try:
            wait_set = _rclpy.WaitSet(1, 1, 0, 0, 0, 0, self._context.handle)
            with subscription.handle, wake.handle:
                while not self._stopping:
                    wait_set.clear_entities()
                    wait_set.add_subscription(subscription.handle)
                    wait_set.add_guard_condition(wake.handle)
                    wait_set.wait(-1)
                    while not self._stopping and (taken := subscription.handle.take_message(
                            subscription.msg_type, True)) is not None:
                        self._callback(*taken)
        except BaseException as error:  # Handed to the executor, which raises it.
            if self._stopping or not self._context.ok():
                return  # Stopped, or the process shuts down (a Ctrl-C): nothing to report.
            self._failure = error
            self._report.trigger()

    def _raise_failure(self) -> None:
        if self._failure is not None:
            raise IntakeError(f'the intake thread of {self.subscription.topic_name} failed: '
                              f'{self._failure!r}') from self._failure
