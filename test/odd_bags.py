"""
A bag of the arm of ``driver_bags`` whose messages come in every layout a reader may meet.

JointStates naming the joints in any order and beside others, frame ids of every length (UTF-8
too), big-endian messages among little-endian ones, empty efforts, a stretch of partial messages
(two joints, then the third), a joint named twice, a field of the wrong length, another driver's
joints; commands with and without layout dimensions and of the wrong length, or JointTrajectories
with no point, one or two, positions only, joints in another order or missing.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
from poem_ros.bags.layout import typestore
from rosbags.rosbag2 import StoragePlugin, Writer

ARM = ('shoulder', 'elbow', 'wrist')
JS = 'sensor_msgs/msg/JointState'
F64_ARRAY = 'std_msgs/msg/Float64MultiArray'
TRAJECTORY = 'trajectory_msgs/msg/JointTrajectory'


def _header(ts: Any, t_ns: int, frame: str) -> Any:
    """Return a Header (a negative second now and then: int32 holds it)."""
    sec = t_ns // 1_000_000_000
    return ts.types['std_msgs/msg/Header'](
        stamp=ts.types['builtin_interfaces/msg/Time'](sec=sec, nanosec=t_ns % 1_000_000_000),
        frame_id=frame)


def _joint_state(ts: Any, rng: np.random.Generator, k: int, t_ns: int, q: np.ndarray,
                 partial: bool) -> list[Any]:
    """Return the JointState message(s) of step k."""
    frame = ['', 'b', 'base', 'base_link', 'bäse', 'x' * 13][k % 6]
    if partial:
        first = ts.types[JS](header=_header(ts, t_ns, frame), name=['elbow', 'shoulder'],
                             position=q[[1, 0]], velocity=-q[[1, 0]], effort=np.array([]))
        second = ts.types[JS](header=_header(ts, t_ns + 1000, ''), name=['wrist'],
                              position=q[2:], velocity=np.array([]) if k % 5 == 0 else -q[2:],
                              effort=q[2:] * 3)
        return [first, second]
    order = rng.permutation(3)
    names = [ARM[i] for i in order]
    pos, vel, eff = q[order], -q[order], 2 * q[order]
    if k % 7 == 3:
        names, pos, vel, eff = names + ['gripper'], np.r_[pos, 0.1], np.r_[vel, 0], np.r_[eff, 1]
    if k % 4 == 0:
        eff = np.array([])
    if k % 97 == 11:
        names = names[:2] + [names[0]]
    if k % 89 == 13:
        vel = vel[:2]
    msgs = [ts.types[JS](header=_header(ts, t_ns, frame), name=names, position=pos,
                         velocity=vel, effort=eff)]
    if k % 3 == 1:
        msgs.append(ts.types[JS](header=_header(ts, t_ns + 500, ''), name=['gripper_finger'],
                                 position=np.array([0.01]), velocity=np.array([]),
                                 effort=np.array([])))
    return msgs


def _command(ts: Any, k: int, t_ns: int, u: np.ndarray, trajectory: bool) -> Any:
    """Return the command of step k."""
    if not trajectory:
        dims = [] if k % 3 else [ts.types['std_msgs/msg/MultiArrayDimension'](
            label='joints' * (k % 4), size=3, stride=3)]
        data = u[:2] if k % 53 == 7 else u
        return ts.types[F64_ARRAY](
            layout=ts.types['std_msgs/msg/MultiArrayLayout'](dim=dims, data_offset=0), data=data)
    point_t = ts.types['trajectory_msgs/msg/JointTrajectoryPoint']
    empty = np.array([])

    def point(effort: np.ndarray, positions: np.ndarray) -> Any:
        return point_t(positions=positions, velocities=empty, accelerations=empty, effort=effort,
                       time_from_start=ts.types['builtin_interfaces/msg/Duration'](
                           sec=0, nanosec=20_000_000))
    names = [list(ARM[::-1]), list(ARM), ['shoulder', 'elbow'], []][k % 4 if k % 11 else 2]
    order = [ARM.index(n) for n in names] if len(names) == 3 else [2, 1, 0]
    points = [point(u[order], empty), point(empty, u)][:1 + k % 2]
    if k % 5 == 2:
        points = [point(empty, u[order])]
    if k % 17 == 4:
        points = []
    return ts.types[TRAJECTORY](header=_header(ts, t_ns, 'world'), joint_names=names,
                                points=points)


def write_odd_bag(path: Path, steps: int = 3000, seed: int = 0, trajectory: bool = False,
                  storage: str = 'mcap') -> None:
    """Write the bag: ``steps`` steps of 20 ms, partial JointStates from step steps // 2 on."""
    ts, rng = typestore(), np.random.default_rng(seed)
    plugin = StoragePlugin.MCAP if storage == 'mcap' else StoragePlugin.SQLITE3
    cmd_t = TRAJECTORY if trajectory else F64_ARRAY
    with Writer(path, version=9, storage_plugin=plugin) as w:
        c_js = w.add_connection('/joint_states', JS, typestore=ts)
        c_cmd = w.add_connection('/arm_controller/commands', cmd_t, typestore=ts)
        for k in range(steps):
            t = k * 20_000_000  # the bag's time; the stamps start 3 s before 0
            q = rng.uniform(-1, 1, 3)
            partial = steps // 2 <= k < steps // 2 + 200
            for j, msg in enumerate(_joint_state(ts, rng, k, t - 3_000_000_000, q, partial)):
                raw = ts.serialize_cdr(msg, JS, little_endian=(k + j) % 9 != 5)
                w.write(c_js, t + 100_000 + j, raw)
            u = rng.uniform(-1, 1, 3)
            raw = ts.serialize_cdr(_command(ts, k, t, u, trajectory), cmd_t,
                                   little_endian=k % 13 != 6)
            w.write(c_cmd, t + 1_000_000, raw)
