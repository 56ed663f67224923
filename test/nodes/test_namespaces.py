"""
Relative topic names: two robots under /robot1 and /robot2 share one graph.

Each served its own actor.
"""

from __future__ import annotations

import math
from pathlib import Path

from node_helpers import linear_pendulum_run, params, PATIENT
import pytest
from ros_helpers import spin_until


def test_two_namespaced_robots_are_each_served_their_own_actor(
    ros_context, executor, tmp_path: Path
) -> None:
    from poem_ros.nodes.policy_server import PolicyServerNode
    from poem_ros.nodes.runtime import latched
    from rclpy.node import Node
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Float64MultiArray, String
    gains = {'robot1': [-1.0, -0.5], 'robot2': [-0.2, 0.0]}
    servers = {}
    for robot, gain in gains.items():
        run = linear_pendulum_run(tmp_path / robot / 'run_0000', gain)
        servers[robot] = PolicyServerNode(
            context=ros_context,
            namespace=robot,
            parameter_overrides=params(
                {'policy_server': {'actor': str(run), 'actor_dir': str(tmp_path / robot),
                                   **PATIENT}}
            ),
        )
        executor.add_node(servers[robot])
    probe = Node('probe', context=ros_context)
    executor.add_node(probe)
    got: dict[str, list[list[float]]] = {r: [] for r in gains}
    pubs = {}
    for robot in gains:
        probe.create_subscription(
            Float64MultiArray,
            f'/{robot}/pendulum/effort_controller/commands',
            lambda m, r=robot: got[r].append(list(m.data)),
            10,
        )
        pubs[robot] = probe.create_publisher(JointState, f'/{robot}/pendulum/joint_states', 10)
    assert servers['robot1'].topics.joint_states == '/robot1/pendulum/joint_states'
    assert servers['robot2'].policy_topic == '/robot2/learner/policy'
    assert spin_until(executor, lambda: all(p.get_subscription_count() == 1 for p in pubs.values())
                      and all(s.pub_cmd is not None and s.pub_cmd.get_subscription_count() == 1
                              for s in servers.values()), timeout=10.0)
    for robot in gains:
        pubs[robot].publish(
            JointState(name=['pendulum_joint'], position=[0.5], velocity=[0.0], effort=[])
        )
    assert spin_until(executor, lambda: all(got.values()), timeout=5.0)
    for robot, (k, _) in gains.items():
        assert got[robot] == [pytest.approx([2.0 * math.tanh(k * 0.5 / 2.0)], abs=1e-9)]
    announce = probe.create_publisher(String, '/robot1/learner/policy', latched())
    swapped = linear_pendulum_run(tmp_path / 'robot1' / 'run_0001', [-2.0, 0.0])
    announce.publish(String(data=str(swapped)))
    assert spin_until(
        executor,
        lambda: (servers['robot1']._install_pending() or servers['robot1'].actor_path)
        == str(swapped),
        timeout=10.0,
    )
    assert servers['robot2'].actor_path.endswith('robot2/run_0000')
