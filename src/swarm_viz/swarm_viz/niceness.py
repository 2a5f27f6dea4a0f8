"""Make a whole process yield the CPU: raise the niceness of each of its threads.

Pure module (Linux ``/proc``, no rclpy). live_view is a viewer on a machine that also runs a
site's control path; at a niceness above the control path's, the scheduler gives the viewer
only the CPU time the control path leaves, so a viewer's burst (a batch of messages, two
scenes) never makes a controller wait. Linux keeps the niceness per thread and new threads
take their creator's, so every thread that exists is changed (DDS starts its threads before a
node is built) and the threads started later (foxglove-sdk's server) inherit it.
"""

from __future__ import annotations

import os
import pathlib

from swarm_viz.errors import VizError

_TASKS = pathlib.Path('/proc/self/task')


def yield_cpu(niceness: int) -> int:
    """Raise every thread of this process to ``niceness`` (never lower one); return how many.

    Raises:
        VizError: ``niceness`` is not 0..19, or the system refused (names the thread).

    """
    if not 0 <= niceness <= 19:
        raise VizError(f'niceness must be 0..19, got {niceness}')
    changed = 0
    for task in sorted(_TASKS.iterdir()):
        thread = int(task.name)
        try:
            if os.getpriority(os.PRIO_PROCESS, thread) < niceness:
                os.setpriority(os.PRIO_PROCESS, thread, niceness)
                changed += 1
        except ProcessLookupError:
            continue  # the thread ended meanwhile
        except OSError as error:
            raise VizError(f'cannot set the niceness of thread {thread} to {niceness}: '
                           f'{error}') from None
    return changed
