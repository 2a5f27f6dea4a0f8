"""Bounded waits for tests without an executor: poll a condition until a deadline."""

from __future__ import annotations

from collections.abc import Callable
import time

_POLL_S = 0.005


def wait_for(condition: Callable[[], object], timeout_s: float, what: str) -> None:
    """Poll ``condition()`` every 5 ms; raise TimeoutError naming ``what`` at the deadline."""
    deadline = time.monotonic() + timeout_s
    while not condition():
        if time.monotonic() > deadline:
            raise TimeoutError(f'timed out after {timeout_s:.1f} s waiting for {what}')
        time.sleep(_POLL_S)
