"""
A policy-server process driven from this process: started on a run, its commands kept.

What `poem bench ros` times and `poem deploy-check` replays a bag through: :func:`serving` starts
the server with the given policy_server keys, waits until it is matched both ways, and keeps every
command with its arrival time; :func:`ros_context` and :func:`close_context` are this process's own
rclpy context, node and executor, torn down in an order that does not crash rcl.
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
import time
from typing import Any, TYPE_CHECKING

from diagnostic_msgs.msg import DiagnosticArray
from poem_ros.bags.layout import topic_names
from poem_ros.nodes.processes import ros_env, start_node
from poem_ros.nodes.runtime import Commands, reliable
from poem_ros.schema import dump_parameters
import rclpy
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from sensor_msgs.msg import JointState

if TYPE_CHECKING:
    from poem_ros.settings import Setup

__all__ = ['spin_until', 'ros_context', 'close_context', 'Served', 'serving']


def spin_until(executor: Any, predicate: Any, timeout: float) -> bool:
    """Spin once at a time until ``predicate()`` or the timeout."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline and not predicate():
        executor.spin_once(timeout_sec=0.01)
    return bool(predicate())


def ros_context() -> tuple[Any, Any, Any]:
    """Return a fresh rclpy context, a node in it and an executor."""
    ctx = Context()
    rclpy.init(context=ctx)
    node = Node('poem_bench', context=ctx)
    executor = SingleThreadedExecutor(context=ctx)
    executor.add_node(node)
    return ctx, node, executor


def close_context(ctx: Any, node: Any, executor: Any) -> None:
    """
    Tear the bench node down.

    Out of the executor and destroyed first, then the executor and the context.

    Call it while the other process still runs: once a CI run crashed (SIGSEGV in the rcl node's
    destruction) when this participant was deleted just as the stopped process's one left the
    graph.
    """
    executor.remove_node(node)
    node.destroy_node()
    executor.shutdown(timeout_sec=1.0)
    rclpy.try_shutdown(context=ctx)


@dataclass
class Served:
    """
    A policy-server process with this process's state publisher, and what came back.

    Command arrival times and its ``~/latency`` reports.
    """

    executor: Any
    pub: Any
    got: list[float] = field(default_factory=list)
    commands: list[Any] = field(default_factory=list)
    reports: list[dict[str, str]] = field(default_factory=list)

    def on_command(self, msg: Any) -> None:
        """Keep a command and when it came."""
        self.got.append(time.perf_counter())
        self.commands.append(msg)

    def await_report(self) -> None:
        """Spin until one more latency report arrives (or 3 s)."""
        n = len(self.reports)
        spin_until(self.executor, lambda: len(self.reports) > n, 3.0)


@contextmanager
def serving(
    cfg: Setup, actor: Path, out: Path, depth: int, **policy_server: Any
) -> Iterator[Served]:
    """
    Start a policy server on ``actor`` (with the given policy_server keys).

    Wait until it is matched both ways, and stop it after the block. Its commands (of the
    configured topics.command_type) are kept with their arrival times.
    """
    names = topic_names(cfg)
    out.mkdir(parents=True, exist_ok=True)
    params = out / 'policy_server.yaml'
    keys = {'actor': str(actor), 'report_every_s': 0.5, **policy_server}
    params.write_text(dump_parameters(cfg.override({'policy_server': keys})))
    proc = start_node('policy_server', params, out / 'logs', env=ros_env())
    ctx, node, executor = ros_context()
    try:
        served = Served(
            executor, node.create_publisher(JointState, names.joint_states, reliable(depth))
        )
        commands = node.create_subscription(Commands(cfg).msg_class, names.commands,
                                            served.on_command, depth)
        node.create_subscription(
            DiagnosticArray,
            '/policy_server/latency',
            lambda m: served.reports.append({kv.key: kv.value for kv in m.status[0].values}),
            10,
        )
        # the server's command publisher in the graph is not yet our subscription matched to it:
        # a command sent in between would be lost, so wait for the match itself
        if not spin_until(executor, lambda: served.pub.get_subscription_count() > 0
                          and commands.get_publisher_count() > 0, 120.0):
            raise RuntimeError(f'the policy server did not come up within 120 s; see {proc.log}')
        yield served
    finally:
        try:
            close_context(ctx, node, executor)
        finally:
            proc.stop()
