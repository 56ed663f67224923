r"""
The `shadow_check` node: the deploy check on the robot's live states, before it is commanded.

A policy server runs in shadow beside it, its ``topics.commands`` pointed at a topic no controller
listens to (``launch/shadow_check.launch.py`` starts both). This node hears the robot's
joint_states and the shadow's commands, pairs each command with the state it answers (by the
state's stamp), and once ``shadow_check.states`` states are answered (or after
``shadow_check.timeout_s``) judges them as `poem deploy-check` judges a bag
(:func:`poem_ros.nodes.deploy_check.judge`): the rate against system.dt, the joint order, the
states against the run's data, actor.onnx's contract, and every command against the offline
actor's through the same limits. The report goes to the log, one line per check, and to
/diagnostics (OK or ERROR naming what failed); the node then ends, status 0 when every check
passed and 1 when one did not. The robot's driver must stamp its joint_states.

    shadow_check --ros-args --params-file my_robot.yaml -p shadow_check.run:=runs/run_0003 \
        -p topics.commands:=shadow/commands
"""

from __future__ import annotations

from collections import Counter
from pathlib import Path
import time
from typing import Any

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
import numpy as np
from poem_ros.bags.layout import node_topics
from poem_ros.bags.reader import MAX_ORDERS, StateLog
from poem_ros.bags.streams import Rows, StateStream
from poem_ros.errors import ConfigError
from poem_ros.nodes.deploy_check import judge, load_reference
from poem_ros.nodes.runtime import (Commands, config_from_node, header_ns, joint_merger,
                                    NODE_OPTIONS, reliable, run_node, state_of, state_qos)
from rclpy.node import Node
from sensor_msgs.msg import JointState

__all__ = ['ShadowCheckNode', 'main']

SECTIONS = ('system', 'data', 'topics', 'policy_server', 'shadow_check')
"""The config the shadow check reads: the run's system, the robot's topics and server keys."""


class ShadowCheckNode(Node):
    """Live states and a shadow server's commands in; the deploy check's report out, then done."""

    def __init__(self, **kwargs: Any) -> None:
        """Read the config, load the run's offline actor, subscribe to states and commands."""
        super().__init__(kwargs.pop('node_name', 'shadow_check'), **NODE_OPTIONS, **kwargs)
        self.cfg = config_from_node(self, SECTIONS)
        self.opts = self.cfg.shadow_check
        run = self.opts.run or self.cfg.policy_server.actor
        if not run:
            raise ConfigError('shadow_check.run (or policy_server.actor) names no run to check')
        self.module, self.sealed = load_reference(run, self.cfg, self.cfg.policy_server.backend)
        self.merger = joint_merger(self.cfg)
        self.commands = Commands(self.cfg)
        self.topics = node_topics(self.cfg, self.resolve_topic_name)
        self.states: dict[int, tuple[np.ndarray, int]] = {}
        self.sent: dict[int, np.ndarray] = {}
        self.orders: Counter[tuple[str, ...]] = Counter()
        self.finished = self.failed = False
        self.result: dict[str, Any] | None = None
        self.started = time.monotonic()
        self.pub_diagnostics = self.create_publisher(DiagnosticArray, '/diagnostics', reliable())
        self.create_subscription(JointState, self.topics.joint_states, self._on_state,
                                 state_qos(self.cfg))
        self.create_subscription(self.commands.msg_class, self.topics.commands, self._on_command,
                                 reliable(100))
        self.create_timer(0.2, self._maybe_judge)
        self.get_logger().info(
            f'checking run {self.sealed.run} on {self.topics.joint_states} against the shadow'
            f' commands on {self.topics.commands} ({self.opts.states} states)'
        )

    def _on_state(self, msg: JointState) -> None:
        """Keep a usable state by its stamp, and the order its message names the joints in."""
        state, _ = state_of(msg, self.merger)
        if state is None:
            return
        t_ns = header_ns(msg)
        names = tuple(str(n) for n in msg.name)
        if names in self.orders or len(self.orders) < MAX_ORDERS:
            self.orders[names] += 1
        if t_ns and len(self.states) < 4 * self.opts.states:
            self.states[t_ns] = (state, time.time_ns())

    def _on_command(self, msg: Any) -> None:
        """Keep a shadow command by the stamp of the state it answers."""
        t_ns = self.commands.answered(msg)
        if t_ns is not None and t_ns in self.states:
            self.sent[t_ns] = np.asarray(self.commands.values(msg), dtype=np.float64)

    def _maybe_judge(self) -> None:
        """Judge once enough states are answered, or the time is up; then finish."""
        late = time.monotonic() - self.started > self.opts.timeout_s
        if self.finished or (len(self.sent) < self.opts.states and not late):
            return
        stamps = np.array(sorted(self.sent), dtype=np.int64)
        if len(stamps) < 2:
            self.get_logger().error(
                f'{len(stamps)} answered state(s) in {self.opts.timeout_s:g} s: is the shadow'
                f' policy server running, on {self.topics.commands}, and does the robot stamp'
                ' its joint_states?'
            )
            self.failed = self.finished = True
            return
        self.result = judge(self.cfg, self.module, self.sealed, self._log(stamps),
                            lambda states, times: np.vstack([self.sent[int(t)] for t in times]),
                            len(stamps), self.opts.tolerance, self.opts.max_outside,
                            self.cfg.policy_server.backend, warm=True)
        self._report(self.result)
        self.failed, self.finished = not self.result['ok'], True

    def _log(self, stamps: np.ndarray) -> StateLog:
        """Return the answered states as a StateLog, as if read from a bag of them."""
        rows = [self.states[int(t)] for t in stamps]
        states = np.vstack([s for s, _ in rows])
        received = np.array([r for _, r in rows], dtype=np.int64)
        n = len(stamps)
        stream = StateStream(stamps=stamps, times=received, states=states,
                             efforts=Rows(np.zeros((n, 0)), np.zeros(n, np.int64)),
                             defects=())
        return StateLog(Path(self.topics.joint_states), stream, None, dict(self.orders), [])

    def _report(self, result: dict[str, Any]) -> None:
        """Log the report line by line and publish the verdict on /diagnostics."""
        log = self.get_logger()
        for line in result['report'].splitlines():
            (log.info if result['ok'] else log.error)(line)
        me = self.get_fully_qualified_name()
        status = DiagnosticStatus(
            level=DiagnosticStatus.OK if result['ok'] else DiagnosticStatus.ERROR,
            name=f'{me}: deploy check', hardware_id=me,
            message='passed' if result['ok'] else f"failed: {', '.join(result['failed'])}",
            values=[KeyValue(key=f['check'], value=('ok: ' if f['ok'] else 'FAIL: ') + f['detail'])
                    for f in result['findings']])
        msg = DiagnosticArray(status=[status])
        msg.header.stamp = self.get_clock().now().to_msg()
        self.pub_diagnostics.publish(msg)

    def close(self) -> None:
        """Say how many states were answered when the node ends without a verdict."""
        if self.result is None:
            self.get_logger().warning(
                f'ended before the check: {len(self.sent)} of {self.opts.states} state(s)'
                ' answered'
            )


def main(args: list[str] | None = None) -> int:
    """Console script ``shadow_check``."""
    return run_node(ShadowCheckNode, args, __doc__)


if __name__ == '__main__':
    raise SystemExit(main())
