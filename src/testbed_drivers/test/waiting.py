"""Bounded waits for the non-ROS tests: poll a condition until a deadline."""

import time


def wait_for(condition, timeout_s, what):
    """Poll ``condition()`` every 5 ms; raise TimeoutError naming ``what`` at the deadline."""
    deadline = time.monotonic() + timeout_s
    while not condition():
        if time.monotonic() > deadline:
            raise TimeoutError(f'timed out after {timeout_s:.1f} s waiting for {what}')
        time.sleep(0.005)
