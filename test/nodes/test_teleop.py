"""
The teleop node: a gamepad's axes as commands, only while the dead-man button is held.

Zero when the pad is quiet.
"""

from __future__ import annotations

import time

from node_helpers import params
import numpy as np
from poem_ros.envs.systems import make_system
from poem_ros.nodes.teleop import joy_command
from poem_ros.settings import load_setup
import pytest
from ros_helpers import spin_until


def test_axes_map_onto_the_action_box_only_with_the_deadman_button() -> None:
    cfg = load_setup(overrides={'teleop': {'axes': [1], 'scale': [0.5], 'deadman_button': 2}})
    system = make_system(cfg)
    assert joy_command([0.0, 1.0], [0, 0, 1], cfg.teleop, system).tolist() == [
        1.0
    ]  # half of the ±2 range
    assert joy_command([0.0, -3.0], [0, 0, 1], cfg.teleop, system).tolist() == [
        -1.0
    ]  # a bad axis value is clipped
    assert joy_command([0.0, 1.0], [1, 1, 0], cfg.teleop, system).tolist() == [
        0.0
    ]  # button released
    assert joy_command([0.0], [0, 0, 1], cfg.teleop, system).tolist() == [
        0.0
    ]  # the pad has no such axis
    arm = load_setup(
        overrides={
            'system': {
                'name': 'robot',
                'joints': ['a', 'b'],
                'action_low': [-1.0, 0.0],
                'action_high': [3.0, 2.0],
            },
            'initial_state': {'kind': 'data'},
            'teleop': {'axes': [0, 3], 'scale': [1.0], 'deadman_button': -1},
        }
    )
    np.testing.assert_allclose(
        joy_command([1.0, 0, 0, -1.0], [], arm.teleop, make_system(arm)), [3.0, 0.0]
    )
    np.testing.assert_allclose(
        joy_command([0.0, 0, 0, 0.0], [], arm.teleop, make_system(arm)), [1.0, 1.0]
    )


def test_the_node_answers_states_with_the_pads_command(ros_context, executor) -> None:
    from poem_ros.nodes.teleop import TeleopNode
    from rclpy.node import Node
    from sensor_msgs.msg import JointState, Joy
    from std_msgs.msg import Float64MultiArray
    teleop = TeleopNode(context=ros_context, parameter_overrides=params(
        {'teleop': {'axes': [1], 'deadman_button': 0, 'joy_timeout': 2.0}}))
    probe = Node('probe', context=ros_context)
    executor.add_node(teleop)
    executor.add_node(probe)
    got: list[list[float]] = []
    probe.create_subscription(Float64MultiArray, '/pendulum/effort_controller/commands',
                              lambda m: got.append(list(m.data)), 10)
    states = probe.create_publisher(JointState, '/pendulum/joint_states', 10)
    joy = probe.create_publisher(Joy, '/joy', 10)
    assert spin_until(
        executor,
        lambda: states.get_subscription_count() == 1
        and joy.get_subscription_count() == 1
        and teleop.pub.get_subscription_count() == 1,
        timeout=10.0,
    )

    def answer() -> list[float]:
        n = len(got)
        states.publish(JointState(name=['pendulum_joint'], position=[0.1], velocity=[0.0]))
        assert spin_until(executor, lambda: len(got) > n, timeout=5.0)
        return got[-1]

    assert answer() == [0.0]  # no pad yet
    joy.publish(Joy(axes=[0.0, -0.5], buttons=[1]))
    assert spin_until(executor, lambda: teleop.command.tolist() == [-1.0], timeout=5.0)
    assert answer() == pytest.approx([-1.0])
    joy.publish(Joy(axes=[0.0, -0.5], buttons=[0]))
    assert spin_until(executor, lambda: teleop.command.tolist() == [0.0], timeout=5.0)
    assert answer() == [0.0]
    joy.publish(Joy(axes=[0.0, 1.0], buttons=[1]))
    assert spin_until(executor, lambda: teleop.command.tolist() == [2.0], timeout=5.0)
    assert spin_until(  # the pad goes quiet for joy_timeout (2 s: a busy machine's pause is not)
        executor, lambda: time.monotonic() - teleop.heard > 2.0, timeout=30.0
    )
    assert answer() == [0.0]
