"""Waiting for a condition in tests: a deadline, never a timing assertion."""

from __future__ import annotations

import time
from collections.abc import Callable

WAIT = 20.0  # s, the default deadline: generous, since a loaded CI machine only makes things later


def wait_until(condition: Callable[[], bool], timeout: float = WAIT) -> bool:
    """True as soon as ``condition()`` holds, polled every 20 ms; else its value at the deadline."""
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if condition():
            return True
        time.sleep(0.02)
    return condition()
