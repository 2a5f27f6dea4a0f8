"""Host settings a latency-critical process may hold: CPU wake-up latency, real-time scheduling.

Pure module (no rclpy). Both are Linux interfaces that need privileges, and both are undone
when the holder releases them or the process ends.

CPU wake-up latency (``CpuLatencyRequest``). At 50 Hz a bridge sleeps 19 of every 20 ms.
Its idle CPUs then enter deep idle states: a C-state on bare metal, a halt that gives the core
back to the host in a VM. Waking one takes 0.05-0.2 ms, and the core comes back with cold
caches. Measured on this project's 2-core VM: the bridge's Python steps ran about five times
slower after each sleep (``cdr.check`` 94 us instead of 18 us) than while the request was held.

Linux's answer is the PM QoS interface ``/dev/cpu_dma_latency``: a process writes the
longest wake-up latency it accepts, in microseconds, as a 32-bit integer, and the request
holds while the file stays open. The kernel then keeps every CPU out of idle states slower
than that. 0 means no idle state at all (idle CPUs poll): the lowest latency, and the most
power. Real-time tools (cyclictest, tuned's latency-performance profile) use the same
interface.

Writing the file needs root, or a udev rule that gives a group write access to it.

Real-time scheduling (``FifoScheduling``). When both sites publish at once, a bridge's threads
compete for the CPUs with every other process; under ``SCHED_FIFO`` a woken bridge thread
runs at once. It applies to every thread of the process, the middleware's receive threads
included, and threads started later inherit it. It needs CAP_SYS_NICE, or an rtprio limit
(``@realtime - rtprio 99`` in ``/etc/security/limits.conf``), as ros2_control's
``thread_priority`` does.
"""

from __future__ import annotations

import os
import struct

from swarm_bridge.errors import HostTuningError

DEVICE = '/dev/cpu_dma_latency'
MAX_LATENCY_US = 2_000_000_000  # The kernel's default value, i.e. no constraint.
_VALUE = struct.Struct('=i')  # The device's format: one native int32.


class CpuLatencyRequest:
    """Hold ``latency_us`` as a PM QoS CPU latency request until ``release`` (or the exit).

    The request is made in the constructor; use it as a context manager, or call
    ``release``. The kernel also drops it when the process ends, however it ends.
    """

    def __init__(self, latency_us: int, device: str = DEVICE) -> None:
        """Open ``device`` and write the request; raise HostTuningError if that fails."""
        if isinstance(latency_us, bool) or not isinstance(latency_us, int):
            raise HostTuningError(f'latency must be an integer number of us, got {latency_us!r}')
        if not 0 <= latency_us <= MAX_LATENCY_US:
            raise HostTuningError(
                f'latency {latency_us} us is outside 0..{MAX_LATENCY_US} us')
        self.latency_us = latency_us
        self.device = device
        try:
            self._fd: int | None = os.open(device, os.O_WRONLY | os.O_CLOEXEC)
        except PermissionError:
            raise HostTuningError(
                f'{device}: permission denied (needs root, or a udev rule that gives this '
                'user write access)') from None
        except OSError as error:
            raise HostTuningError(f'{device}: {error.strerror} (a Linux PM QoS interface; '
                                  'other systems have none)') from None
        try:
            written = os.write(self._fd, _VALUE.pack(latency_us))
        except OSError as error:
            self.release()
            raise HostTuningError(f'{device}: writing the request failed: '
                                  f'{error.strerror}') from None
        if written != _VALUE.size:
            self.release()
            raise HostTuningError(f'{device}: took {written} of {_VALUE.size} bytes')

    @property
    def held(self) -> bool:
        """Whether the request is still in force."""
        return self._fd is not None

    def release(self) -> None:
        """Withdraw the request (closing the file does it); idempotent."""
        if self._fd is not None:
            fd, self._fd = self._fd, None
            os.close(fd)

    def __enter__(self) -> CpuLatencyRequest:
        """Return the held request."""
        return self

    def __exit__(self, *exc_info: object) -> None:
        """Release the request."""
        self.release()


def current_latency_us(device: str = DEVICE) -> int:
    """Return the latency now in force: the strictest request held, or the kernel default."""
    try:
        with open(device, 'rb') as file:
            data = file.read(_VALUE.size)
    except OSError as error:
        raise HostTuningError(f'{device}: {error.strerror}') from None
    if len(data) != _VALUE.size:
        raise HostTuningError(f'{device}: read {len(data)} bytes, expected {_VALUE.size}')
    return int(_VALUE.unpack(data)[0])


MAX_FIFO_PRIORITY = 99


class FifoScheduling:
    """Every thread of this process under ``SCHED_FIFO`` at ``priority`` until ``release``.

    Set in the constructor; use it as a context manager, or call ``release``, which puts the
    process's threads (those started since included) back under the calling thread's policy
    and priority of before.
    """

    def __init__(self, priority: int) -> None:
        """Switch every thread; raise HostTuningError (and switch none) if that fails."""
        if isinstance(priority, bool) or not isinstance(priority, int):
            raise HostTuningError(f'priority must be an integer, got {priority!r}')
        if not 1 <= priority <= MAX_FIFO_PRIORITY:
            raise HostTuningError(f'SCHED_FIFO priority {priority} is outside 1..'
                                  f'{MAX_FIFO_PRIORITY}')
        self.priority = priority
        self._held = False
        self._before = (os.sched_getscheduler(0), os.sched_getparam(0).sched_priority)
        try:
            self._set_all(os.SCHED_FIFO, priority)
        except PermissionError:
            self._set_all(*self._before)
            raise HostTuningError(
                f'SCHED_FIFO priority {priority}: permission denied (needs CAP_SYS_NICE, or an '
                'rtprio limit such as "@realtime - rtprio 99" in /etc/security/limits.conf)'
            ) from None
        self._held = True

    @property
    def held(self) -> bool:
        """Whether the process's threads are under SCHED_FIFO by this object."""
        return self._held

    def release(self) -> None:
        """Put every thread back as the process was; idempotent."""
        if self._held:
            self._held = False
            self._set_all(*self._before)

    def __enter__(self) -> FifoScheduling:
        """Return the held setting."""
        return self

    def __exit__(self, *exc_info: object) -> None:
        """Release the setting."""
        self.release()

    @staticmethod
    def _set_all(policy: int, priority: int) -> None:
        for tid in os.listdir('/proc/self/task'):
            try:
                os.sched_setscheduler(int(tid), policy, os.sched_param(priority))
            except ProcessLookupError:
                continue  # The thread ended meanwhile.
