"""
Shared fixtures. ROS discovery stays on this host, on a per-run domain.

The environment is set at import time, before any test module imports rclpy; rclpy itself is
imported lazily inside the fixtures, so tests that do not use ROS never load it.
"""

from __future__ import annotations

import os

import pytest

os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
os.environ.setdefault('ROS_DOMAIN_ID', str(30 + os.getpid() % 60))

from ros_helpers import spin_until  # noqa: E402,F401  (re-exported for convenience)


@pytest.fixture
def ros_context():
    """Yield a fresh, initialised rclpy Context per test; shut down afterwards."""
    import rclpy
    from rclpy.context import Context

    ctx = Context()
    rclpy.init(context=ctx)
    try:
        yield ctx
    finally:
        rclpy.try_shutdown(context=ctx)


@pytest.fixture
def executor(ros_context):
    """
    Yield a SingleThreadedExecutor bound to `ros_context`.

    Its nodes are closed and destroyed afterwards.
    """
    from rclpy.executors import SingleThreadedExecutor

    ex = SingleThreadedExecutor(context=ros_context)
    try:
        yield ex
    finally:
        for node in ex.get_nodes():  # closed and destroyed, so no publisher outlives its test
            close = getattr(node, 'close', None)
            if close is not None:
                close()
            node.destroy_node()
        ex.shutdown(timeout_sec=1.0)
