"""
What every poem_ros node shares: its config from ROS parameters, QoS, and the main loop.

A node is started with the same parameter file the learner and ``poem`` read (``--ros-args
--params-file config/pendulum.yaml``); every parameter it is given is a config key (``system.dt``,
``sim.mode`` …), declared from the overrides and checked by :mod:`poem_ros.settings`, so a misspelt
key stops the node with the list of valid ones instead of being ignored.
"""

from __future__ import annotations

import signal
import sys
from typing import Any, TYPE_CHECKING

from builtin_interfaces.msg import Duration, Time
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
import numpy as np
from poem_ros.bags.layout import command_joints, JointMerger, state_spec, trajectory_action
from poem_ros.errors import PoemError
from poem_ros.nodes.parameters import declare_settings, resolve_overrides
from poem_ros.settings import Setup
import rclpy
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.signals import SignalHandlerOptions
from std_msgs.msg import Float64MultiArray, MultiArrayDimension, MultiArrayLayout
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

if TYPE_CHECKING:
    from collections.abc import Callable, Collection

    from rclpy.context import Context
    from rclpy.node import Node

__all__ = [
    'NODE_OPTIONS',
    'PUBLISHER_DEPTH',
    'config_from_node',
    'reliable',
    'state_qos',
    'latched',
    'stamp',
    'joint_merger',
    'state_of',
    'Commands',
    'status_array',
    'status_values',
    'run_node',
    'spin_node',
]

NODE_OPTIONS: dict[str, Any] = {}
PUBLISHER_DEPTH = 1000
"""History of the publishers whose every message a recorder must get (sim states, rewards,
episodes; the behaviour's commands): as deep as the recorder's queue, so a lagging recorder loses
nothing."""


def config_from_node(node: Node, sections: Collection[str], live: frozenset[str] = frozenset(),
                     apply: Callable[[Setup], None] | None = None) -> Setup:
    """
    Return the node's parameter overrides as a full, checked Setup.

    The keys of ``sections``, the config the node reads, then declared with their descriptors
    (:func:`~poem_ros.nodes.parameters.declare_settings`: ``live`` keys are handed to ``apply``,
    others refused).
    """
    setup = resolve_overrides(node)
    declare_settings(node, setup, sections, live, apply)
    return setup


def reliable(depth: int = 10) -> QoSProfile:
    """
    RELIABLE, KEEP_LAST, volatile: the layout topics' QoS.

    ros2_control's default is compatible.
    """
    return QoSProfile(
        reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST, depth=depth
    )


def state_qos(cfg: Setup, depth: int = 10) -> QoSProfile:
    """
    Return the QoS of a joint_states subscription (topics.state_qos).

    reliable, or best effort, which also matches the best-effort publishers many drivers use.
    """
    if cfg.topics.state_qos == 'best_effort':
        return QoSProfile(
            reliability=ReliabilityPolicy.BEST_EFFORT, history=HistoryPolicy.KEEP_LAST, depth=depth
        )
    return reliable(depth)


def latched() -> QoSProfile:
    """RELIABLE, TRANSIENT_LOCAL, depth 1: a late subscriber still gets the last message."""
    return QoSProfile(
        reliability=ReliabilityPolicy.RELIABLE,
        history=HistoryPolicy.KEEP_LAST,
        depth=1,
        durability=DurabilityPolicy.TRANSIENT_LOCAL,
    )


ANSWERS = 'answers:'
"""Label prefix of a Float64MultiArray command's layout dimension naming the state stamp it answers
(``answers:SEC.NANOSEC``); a JointTrajectory command carries that stamp in its header, with this as
frame_id."""


class Commands:
    """
    Commands on the configured type (topics.command_type).

    Float64MultiArray for ros2_control's forward_command_controller, or JointTrajectory of one
    point for a joint_trajectory_controller (the effort per joint, time_from_start one system.dt).
    Both carry the stamp of the state they answer, so a lock-step sim pairs the two (the
    controllers ignore the layout and take the header as the start time).
    """

    def __init__(self, cfg: Setup) -> None:
        """Read the type and joints of ``cfg``'s command topic."""
        self.trajectory = cfg.topics.command_type == 'trajectory'
        self.spec = state_spec(cfg)
        self.joints = command_joints(self.spec)
        self.dt_ns = int(round(float(cfg.system.dt) * 1e9))
        if self.trajectory:
            self.msg_class: type = JointTrajectory
        else:
            self.msg_class = Float64MultiArray

    def answer(self, state_msg: Any, action: np.ndarray) -> Any:
        """Return the command for one state, tagged with that state's stamp."""
        return self._message(action, state_msg.header.stamp)

    def plain(self, action: np.ndarray) -> Any:
        """Return an untagged command (a safe or a stale-state command: it answers no state)."""
        return self._message(action, None)

    def _message(self, action: np.ndarray, stamp: Any) -> Any:
        """Return the message holding ``action``."""
        values = [float(a) for a in action]
        if self.trajectory:
            msg = JointTrajectory(joint_names=self.joints, points=[JointTrajectoryPoint(
                effort=values, time_from_start=Duration(sec=self.dt_ns // 1_000_000_000,
                                                        nanosec=self.dt_ns % 1_000_000_000))])
            if stamp is not None:
                msg.header.stamp, msg.header.frame_id = stamp, ANSWERS
            return msg
        if stamp is None:
            return Float64MultiArray(data=values)
        dim = MultiArrayDimension(
            label=f'{ANSWERS}{stamp.sec}.{stamp.nanosec:09d}', size=len(values), stride=len(values)
        )
        return Float64MultiArray(layout=MultiArrayLayout(dim=[dim]), data=values)

    def values(self, command: Any) -> Any:
        """
        Return the action a command holds.

        A JointTrajectory's in the configured joint order; empty where it names another set of
        joints or has no point.
        """
        if self.trajectory:
            return trajectory_action(command, self.spec)
        return command.data

    def answered(self, command: Any) -> int | None:
        """
        Return the stamp (ns) of the state a command answers.

        Or None for an untagged command.
        """
        if self.trajectory:
            if command.header.frame_id != ANSWERS:
                return None
            return header_ns(command)
        for dim in command.layout.dim:
            if dim.label.startswith(ANSWERS):
                sec, _, nsec = dim.label[len(ANSWERS):].partition('.')
                if sec.isdigit() and nsec.isdigit():
                    return int(sec) * 1_000_000_000 + int(nsec)
        return None


def status_array(node: Node, message: str, values: dict[str, Any], error: bool = False) -> Any:
    """
    Return a DiagnosticArray with one status named after the node.

    What it is doing and its counts (the ``~/status`` of the sim and the recorder, by which ``poem
    demo`` ends a phase on evidence rather than on a timer).
    """
    status = DiagnosticStatus(
        level=DiagnosticStatus.ERROR if error else DiagnosticStatus.OK,
        name=node.get_name(),
        message=message,
        values=[KeyValue(key=k, value=str(v)) for k, v in values.items()],
    )
    msg = DiagnosticArray(status=[status])
    msg.header.stamp = node.get_clock().now().to_msg()
    return msg


def status_values(msg: Any) -> tuple[str, dict[str, str]]:
    """Return the message and the key/value pairs of a :func:`status_array`."""
    if not msg.status:
        return '', {}
    return msg.status[0].message, {kv.key: kv.value for kv in msg.status[0].values}


def stamp(t_ns: int) -> Any:
    """builtin_interfaces/Time of a time in nanoseconds."""
    return Time(sec=int(t_ns // 1_000_000_000), nanosec=int(t_ns % 1_000_000_000))


def joint_merger(cfg: Setup) -> JointMerger:
    """
    Return the merger of partial JointState messages a node that reads states keeps.

    topics.joint_max_age.
    """
    return JointMerger(state_spec(cfg), int(cfg.topics.joint_max_age * 1e9))


def header_ns(msg: Any) -> int:
    """Return a stamped message's header stamp in nanoseconds (0: the sender set none)."""
    return int(msg.header.stamp.sec) * 1_000_000_000 + int(msg.header.stamp.nanosec)


def state_of(msg: Any, merger: JointMerger) -> tuple[np.ndarray | None, str]:
    """
    Return the raw state a JointState message completes, or None and why not.

    Joints missing or stale, lengths wrong, NaN/inf; :data:`OTHER_JOINTS` for another driver's
    message.
    """
    state, _, why = merger.update(list(msg.name), msg.position, msg.velocity, msg.effort,
                                  header_ns(msg))
    if state is None:
        return None, why
    if not np.all(np.isfinite(state)):
        return None, 'state holds NaN/inf'
    return state, ''


def spin_node(node: Node, context: Context | None = None) -> None:
    """Spin until the context shuts down or the node says it is finished (``node.finished``)."""
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    try:
        while rclpy.ok(context=context) and not getattr(node, 'finished', False):
            try:
                executor.spin_once(timeout_sec=0.1)
            except Exception:
                # A signal can shut the context down between ok() and the wait (an RCLError then).
                if rclpy.ok(context=context):
                    raise
                break
    finally:
        executor.shutdown(timeout_sec=1.0)


def run_node(
    make: Callable[[], Node], args: list[str] | None = None, doc: str | None = None
) -> int:
    """
    Return the Jazzy-safe main of a console script.

    init, build, spin, always close and shut down.

    ``-h``/``--help`` before ``--ros-args`` prints ``doc`` (the node module's docstring) and the
    config groups it reads. The first SIGINT or SIGTERM asks the node to finish: one with
    ``request_stop(why)`` (the recorder, which first writes what it has received) spins on until it
    says it is finished, any other leaves its spin loop at once; either way it is closed, destroyed
    and shut down in order, never interrupted inside an rclpy call (where a KeyboardInterrupt once
    crashed a node's teardown with SIGSEGV). A second signal interrupts. A finished node ends with
    status 0; a config error with one line and status 2; a node that stopped on a failure of its
    own (``node.failed``, e.g. a recorder whose disk is full) with status 1.
    """
    argv = sys.argv if args is None else args
    own = argv[1:argv.index('--ros-args')] if '--ros-args' in argv else argv[1:]
    if {'-h', '--help'} & set(own):
        print((doc or '').strip())
        print('\nParameters are poem_ros config keys (see config/*.yaml); pass them with\n'
              '  --ros-args --params-file config/pendulum.yaml -p group.key:=value')
        return 0
    rclpy.init(args=argv, signal_handler_options=SignalHandlerOptions.NO)
    node = None
    asked: list[int] = []

    def on_signal(signum: int, _frame: Any) -> None:
        """Make the first SIGINT/SIGTERM ask the node to finish; the next one interrupts."""
        if node is None or asked:
            raise KeyboardInterrupt
        asked.append(signum)
        if hasattr(node, 'request_stop'):
            node.request_stop(signal.Signals(signum).name)
        else:
            node.finished = True

    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, on_signal)
    try:
        node = make()
        spin_node(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except PoemError as exc:
        print(f'error: {exc}', file=sys.stderr)
        return 2
    finally:
        if node is not None:
            close = getattr(node, 'close', None)
            if close is not None:
                close()
            node.destroy_node()
        rclpy.try_shutdown()
    return 1 if getattr(node, 'failed', False) else 0
