"""
Helpers for in-process rclpy tests.

Importable as `ros_helpers`: pyproject puts test/ on sys.path.

Imports nothing from ROS at module level, so non-ROS tests that import it pay nothing.
"""

from __future__ import annotations

import time
from typing import Callable


def spin_until(executor, predicate: Callable[[], bool], timeout: float = 5.0,
               step: float = 0.05) -> bool:
    """
    Spin `executor` once at a time until `predicate()` is true or `timeout` seconds pass.

    Returns the final value of `predicate()`, so `assert spin_until(ex, lambda: len(got) >= 3)`
    fails cleanly on timeout instead of hanging.
    """
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if predicate():
            return True
        executor.spin_once(timeout_sec=step)
    return bool(predicate())
