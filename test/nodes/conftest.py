"""Node-test fixtures."""

from __future__ import annotations

from pathlib import Path

from node_helpers import linear_pendulum_run
import pytest
from ros_helpers import spin_until


@pytest.fixture
def actor_file(tmp_path: Path) -> Path:
    """Return a valid pendulum actor.pt2 (gain [-1, -0.5])."""
    return linear_pendulum_run(tmp_path / 'run_actor', [-1.0, -0.5]) / 'actor.pt2'


@pytest.fixture
def rig(ros_context, executor):
    """Return a probe node publishing states and collecting commands, added to the executor."""
    from poem_ros.nodes.runtime import latched
    from rclpy.node import Node
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Float64MultiArray, String

    class Rig:
        def __init__(self) -> None:
            self.node = Node('probe', context=ros_context)
            self.commands: list[list[float]] = []
            self.node.create_subscription(
                Float64MultiArray,
                '/pendulum/effort_controller/commands',
                lambda m: self.commands.append(list(m.data)),
                50,
            )
            self.states = self.node.create_publisher(JointState, '/pendulum/joint_states', 50)
            self.policy = self.node.create_publisher(String, '/learner/policy', latched())
            executor.add_node(self.node)

        def send(self, theta: float, omega: float, name: str = 'pendulum_joint') -> None:
            self.states.publish(
                JointState(name=[name], position=[theta], velocity=[omega], effort=[])
            )

        def answer(
            self, theta: float, omega: float, name: str = 'pendulum_joint', timeout: float = 5.0
        ) -> list[float]:
            n = len(self.commands)
            self.send(theta, omega, name)
            assert spin_until(executor, lambda: len(self.commands) > n, timeout=timeout)
            return self.commands[-1]

    return Rig()
