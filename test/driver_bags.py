"""
A bag as a real arm's drivers log it.

A 3-joint arm on /joint_states with measured effort, a gripper driver on the same topic, commands
on a forward_command_controller's topic, no reward and no episode topic.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
from poem_ros.bags.layout import typestore
from rosbags.rosbag2 import StoragePlugin, Writer

ARM = ('shoulder', 'elbow', 'wrist')
COMMANDS = '/arm_controller/commands'
LOW, HIGH = np.array([-3.0, -2.0, -1.0]), np.array([3.0, 2.0, 4.0])


def arm_config(**more: Any) -> dict[str, Any]:
    """Return the robot config of that arm (an override tree for load_setup)."""
    tree: dict[str, Any] = {
        'system': {
            'name': 'robot',
            'joints': list(ARM),
            'state_fields': ['position', 'velocity'],
            'dt': 0.02,
            'action_low': LOW.tolist(),
            'action_high': HIGH.tolist(),
            'state_low': [-3.0] * 3 + [-6.0] * 3,
            'state_high': [3.0] * 3 + [6.0] * 3,
            'reward_target': [0.5, -0.3, 0.2, 0.0, 0.0, 0.0],
        },
        'initial_state': {'kind': 'data'},
        'topics': {'namespace': '/', 'joint_states': '/joint_states', 'commands': COMMANDS},
    }
    for key, value in more.items():
        (
            tree.setdefault(key, {}).update(value)
            if isinstance(value, dict)
            else tree.update({key: value})
        )
    return tree


def arm_step(
    q: np.ndarray, v: np.ndarray, u: np.ndarray, dt: float = 0.02
) -> tuple[np.ndarray, np.ndarray]:
    """Three damped, gravity-loaded joints (semi-implicit Euler)."""
    v = v + dt * (u - 4.0 * np.sin(q) - 0.5 * v)
    return q + dt * v, v


def _command(ts: Any, cmd_t: str, layout: Any, u: np.ndarray) -> Any:
    """One command message of either type."""
    if cmd_t == 'std_msgs/msg/Float64MultiArray':
        return ts.types[cmd_t](layout=layout, data=u.copy())
    duration = ts.types['builtin_interfaces/msg/Duration'](sec=0, nanosec=20_000_000)
    point = ts.types['trajectory_msgs/msg/JointTrajectoryPoint'](
        positions=np.array([]),
        velocities=np.array([]),
        accelerations=np.array([]),
        effort=u[::-1].copy(),
        time_from_start=duration,
    )
    header = ts.types['std_msgs/msg/Header'](
        stamp=ts.types['builtin_interfaces/msg/Time'](sec=0, nanosec=0), frame_id=''
    )
    return ts.types[cmd_t](header=header, joint_names=list(ARM[::-1]), points=[point])


def write_arm_bag(path: Path, episodes: int = 6, steps: int = 40, seed: int = 0,
                  trajectory: bool = False) -> dict[str, np.ndarray]:
    """
    Write the bag; return the states (E, T, 6) and the commands (E, T - 1, 3) it logged.

    Commands as Float64MultiArray, or as a joint_trajectory_controller's JointTrajectory with the
    joints named in another order.
    """
    ts, rng = typestore(), np.random.default_rng(seed)
    js = 'sensor_msgs/msg/JointState'
    cmd_t = (
        'trajectory_msgs/msg/JointTrajectory' if trajectory else 'std_msgs/msg/Float64MultiArray'
    )
    header, time_ = ts.types['std_msgs/msg/Header'], ts.types['builtin_interfaces/msg/Time']
    layout = ts.types['std_msgs/msg/MultiArrayLayout'](dim=[], data_offset=0)
    states = np.zeros((episodes, steps, 6))
    commands = np.zeros((episodes, steps - 1, 3))

    def stamp(t_ns: int) -> Any:
        return header(
            stamp=time_(sec=t_ns // 1_000_000_000, nanosec=t_ns % 1_000_000_000), frame_id=''
        )

    with Writer(path, version=9, storage_plugin=StoragePlugin.MCAP) as w:
        c_js = w.add_connection('/joint_states', js, typestore=ts)
        c_cmd = w.add_connection(COMMANDS, cmd_t, typestore=ts)
        t0 = 0
        for e in range(episodes):
            q, v = rng.uniform(-1, 1, 3), np.zeros(3)
            u = np.zeros(3)
            for k in range(steps):
                t = t0 + k * 20_000_000
                states[e, k] = np.r_[q, v]
                measured = (
                    u + 4.0 * np.sin(q) + rng.normal(0, 0.05, 3)
                )  # what the motors report, not the command
                msg = ts.types[js](
                    header=stamp(t),
                    name=list(ARM),
                    position=q.copy(),
                    velocity=v.copy(),
                    effort=measured,
                )
                w.write(c_js, t + 100_000, ts.serialize_cdr(msg, js))
                for half in (
                    0,
                    10_000_000,
                ):  # the gripper driver, at twice the rate, position only
                    grip = ts.types[js](
                        header=stamp(t + half),
                        name=['gripper_finger'],
                        position=np.array([0.01]),
                        velocity=np.array([]),
                        effort=np.array([]),
                    )
                    w.write(c_js, t + half + 300_000, ts.serialize_cdr(grip, js))
                if k == steps - 1:
                    break
                u = np.clip(0.7 * u + rng.normal(0, 1.5, 3), LOW, HIGH)
                commands[e, k] = u
                w.write(
                    c_cmd, t + 1_000_000, ts.serialize_cdr(_command(ts, cmd_t, layout, u), cmd_t)
                )
                q, v = arm_step(q, v, u)
            t0 += (steps + 50) * 20_000_000
    return {'states': states, 'commands': commands}
