"""
The `behaviour` node: answers every state with a command from a behaviour policy.

``behavior.kind``: random (uniform in the torque limits; N(0, noise_std²) for the LQR),
noisy-linear (u = K x + noise), energy (the pendulum's energy-pumping swing-up), zero, and sweep
(``behavior.levels`` equally spaced actions between the limits, one level held per episode, in
turn: with the sim cycling through grid start states it logs the thesis's grid over topics).
Seeded by ``behavior.seed``, so a lock-step run is reproducible.

    behaviour --ros-args --params-file config/pendulum.yaml -p behavior.kind:=energy
"""

from __future__ import annotations

from typing import Any

import numpy as np
from poem_ros.bags.layout import node_topics, OTHER_JOINTS, state_spec
from poem_ros.envs.behaviours import behaviour_policy, sweep_levels
from poem_ros.envs.systems import make_system
from poem_ros.nodes.runtime import (Commands, config_from_node, joint_merger, NODE_OPTIONS,
                                    PUBLISHER_DEPTH, reliable, run_node, state_of, state_qos)
from rclpy.node import Node
from sensor_msgs.msg import JointState

__all__ = ['BehaviourNode', 'main']

SECTIONS = ('system', 'behavior', 'topics')
"""The config sections the behaviour node reads: the ROS parameters it declares."""


class BehaviourNode(Node):
    """State in, behaviour action out, one command per state."""

    def __init__(self, **kwargs: Any) -> None:
        """Build the configured behaviour policy and wire its topics."""
        super().__init__(kwargs.pop('node_name', 'behaviour'), **NODE_OPTIONS, **kwargs)
        self.cfg = config_from_node(self, SECTIONS)
        self.system = make_system(self.cfg)
        self.spec = state_spec(self.cfg)
        self.merger = joint_merger(self.cfg)
        self.topics = node_topics(self.cfg, self.resolve_topic_name)
        rng = np.random.default_rng(int(self.cfg.behavior.seed))
        self.sweep = self.cfg.behavior.kind == 'sweep'
        if self.sweep:
            self.levels = sweep_levels(self.system, int(self.cfg.behavior.levels))
            self.starts = 0
        else:
            self.policy = behaviour_policy(self.cfg.behavior, self.system, rng)
        self.answered = 0
        self.ignored = 0
        self.commands = Commands(self.cfg)
        self.pub = self.create_publisher(
            self.commands.msg_class, self.topics.commands, reliable(PUBLISHER_DEPTH)
        )  # logged
        self.create_subscription(
            JointState, self.topics.joint_states, self._on_state, state_qos(self.cfg)
        )
        self.get_logger().info(f"behaviour '{self.cfg.behavior.kind}' on {self.topics.namespace}")

    def _on_state(self, msg: JointState) -> None:
        """
        Publish the behaviour's action for this state.

        Unusable states are counted and skipped.
        """
        state, why = state_of(msg, self.merger)
        if state is None and why == OTHER_JOINTS:
            return
        if state is None:
            self.ignored += 1
            self.get_logger().warning(
                f'{why} (state ignored; {self.ignored} so far)', throttle_duration_sec=2.0
            )
            return
        if self.sweep:
            self.starts += len(msg.effort) == 0
            action = self.levels[(self.starts - 1) % len(self.levels)]
        else:
            action = np.asarray(self.policy(state.reshape(1, -1)), np.float64).reshape(-1)
        self.pub.publish(self.commands.answer(msg, action))
        self.answered += 1


def main(args: list[str] | None = None) -> int:
    """Console script ``behaviour``."""
    return run_node(BehaviourNode, args, __doc__)


if __name__ == '__main__':
    raise SystemExit(main())
