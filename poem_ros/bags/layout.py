"""
The topic layout of poem_ros in one place: names, message types, and state <-> JointState.

The sim node, the recorder, the bag writer and the reader all take topic names and the mapping
between a raw state vector and a ``sensor_msgs/JointState`` from here, so they cannot disagree.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import IntEnum
import functools
from typing import Any, TYPE_CHECKING

import numpy as np
from poem_ros.envs.systems import make_system
from poem_ros.errors import BagError, ConfigError
from rosbags.typesys import get_typestore, Stores

if TYPE_CHECKING:
    from collections.abc import Callable, Sequence

    from poem_ros.bags.sections import ReadsBagSections
    from rosbags.typesys.store import Typestore

__all__ = [
    'JOINT_STATE_TYPE',
    'COMMAND_TYPE',
    'COMMAND_TYPES',
    'TRAJECTORY_TYPE',
    'command_joints',
    'trajectory_action',
    'REWARD_TYPE',
    'EPISODE_TYPE',
    'EpisodeEvent',
    'TopicNames',
    'StateSpec',
    'typestore',
    'topic_names',
    'node_topics',
    'state_spec',
    'joint_index',
    'state_from_joint_state',
    'joint_state_fields',
    'JointMerger',
    'OTHER_JOINTS',
]

JOINT_STATE_TYPE = 'sensor_msgs/msg/JointState'
COMMAND_TYPE = 'std_msgs/msg/Float64MultiArray'
TRAJECTORY_TYPE = 'trajectory_msgs/msg/JointTrajectory'
"""Commands of a joint_trajectory_controller: the action is its first point's effort (or, without
one, positions)."""
COMMAND_TYPES = {'multiarray': COMMAND_TYPE, 'trajectory': TRAJECTORY_TYPE}
"""topics.command_type -> the message type of the commands topic."""
REWARD_TYPE = 'std_msgs/msg/Float64'
EPISODE_TYPE = 'std_msgs/msg/Int64MultiArray'


class EpisodeEvent(IntEnum):
    """Second element of an episode message ``data = [episode_id, event]``."""

    START = 0
    TERMINATED = 1
    TRUNCATED = 2


@dataclass(frozen=True)
class TopicNames:
    """Fully resolved topic names of one system's layout."""

    namespace: str
    joint_states: str
    commands: str
    reward: str
    episode: str
    command_type: str = COMMAND_TYPE

    def types(self) -> dict[str, str]:
        """Topic name -> message type name, in publishing order."""
        return {self.joint_states: JOINT_STATE_TYPE, self.commands: self.command_type,
                self.reward: REWARD_TYPE, self.episode: EPISODE_TYPE}


@dataclass(frozen=True)
class StateSpec:
    """
    Which JointState joints and fields make the raw state, and the action size.

    Each field over every joint: positions, then velocities, then efforts where configured.
    """

    joints: tuple[str, ...]
    fields: tuple[str, ...]
    action_dim: int

    @property
    def use_velocity(self) -> bool:
        """Whether the state holds velocities."""
        return 'velocity' in self.fields

    @property
    def state_dim(self) -> int:
        """Length of the raw state vector."""
        return len(self.joints) * len(self.fields)


@functools.cache
def typestore() -> Typestore:
    """Return the ROS 2 Jazzy message types (built once; rosbags needs them to serialise)."""
    return get_typestore(Stores.ROS2_JAZZY)


def _in_root(name: str) -> str:
    """Return a name resolved in the root namespace (what offline tools and bags see)."""
    return name if name.startswith('/') else '/' + name


def topic_names(cfg: ReadsBagSections) -> TopicNames:
    """
    Return the four layout topics for a config, as absolute names.

    :func:`node_topics` of a node in the root namespace.
    """
    return node_topics(cfg, _in_root)


def node_topics(cfg: ReadsBagSections, resolve: Callable[[str], str]) -> TopicNames:
    """
    Return a node's layout topics.

    Names relative to ``topics.namespace`` (empty: ``<system.name>``), which is itself relative
    unless given absolute, resolved under the node's namespace by ``resolve``
    (``Node.resolve_topic_name``), so ``-r __ns:=/robot1`` moves them all; an absolute name is
    kept.
    """
    t = cfg.topics
    ns = (t.namespace or cfg.system.name).rstrip('/')

    def name(topic: str) -> str:
        """Resolve a layout topic under the namespace (an absolute name stays as it is)."""
        return resolve(topic if topic.startswith('/') else f"{ns}/{topic.strip('/')}")
    return TopicNames(
        namespace=resolve(ns or '/'),
        joint_states=name(t.joint_states),
        commands=name(t.commands),
        reward=name(t.reward),
        episode=name(t.episode),
        command_type=COMMAND_TYPES[t.command_type],
    )


def state_spec(cfg: ReadsBagSections) -> StateSpec:
    """Return the state mapping of a config, checked against the system's state dimension."""
    system = make_system(cfg)
    ds, da = system.state_dim, system.action_dim
    joints = tuple(cfg.topics.joints) or system.joints
    spec = StateSpec(joints=joints, fields=tuple(system.state_fields), action_dim=da)
    if len(set(joints)) != len(joints):
        raise ConfigError(f'topics.joints names a joint twice: {list(joints)}')
    if spec.state_dim != ds:
        per = ' and '.join(spec.fields)
        raise ConfigError(f'topics.joints names {len(joints)} joint(s) ({per} each) but system '
                          f"'{cfg.system.name}' has state_dim {ds}")
    return spec


def joint_index(names: Sequence[str], spec: StateSpec) -> np.ndarray:
    """
    Return the indices of the spec's joints in a message's ``name`` list.

    Extra joints are ignored; a joint of the spec named twice makes the message ambiguous, so it is
    refused.
    """
    twice = sorted({j for j in spec.joints if list(names).count(j) > 1})
    if twice:
        raise BagError(f'joint_states names joint(s) {twice} more than once: {list(names)}')
    where = {n: i for i, n in enumerate(names)}
    missing = [j for j in spec.joints if j not in where]
    if missing:
        raise BagError(f'joint_states names {list(names)} lack joint(s) {missing} '
                       f'(expected {list(spec.joints)}; map others with topics.joints)')
    return np.array([where[j] for j in spec.joints], dtype=np.intp)


def state_from_joint_state(names: Sequence[str], position: np.ndarray, velocity: np.ndarray,
                           spec: StateSpec, index: np.ndarray | None = None,
                           effort: np.ndarray | None = None) -> np.ndarray:
    """
    Raw state = each of the spec's fields (positions, velocities, efforts) of its joints.

    Looked up by name.
    """
    idx = joint_index(names, spec) if index is None else index
    given = {
        'position': position,
        'velocity': velocity,
        'effort': np.empty(0) if effort is None else effort,
    }
    parts = []
    for f in spec.fields:
        values = np.asarray(given[f], np.float64).reshape(-1)
        if values.shape != (len(names),):
            raise BagError(
                f'joint_states has {values.size} {f} value(s) for {len(names)} joint name(s)'
            )
        parts.append(values[idx])
    return np.concatenate(parts)


def command_joints(spec: StateSpec) -> list[str]:
    """
    Return the joint names a JointTrajectory command carries.

    The spec's joints when there is one actuator per joint, else none (the effort then comes in
    actuator order, as :func:`trajectory_action` reads it).
    """
    return list(spec.joints) if spec.action_dim == len(spec.joints) else []


def trajectory_action(msg: Any, spec: StateSpec) -> np.ndarray:
    """
    Return the action a JointTrajectory command carries.

    Its first point's effort, else its positions, in the spec's joint order where the message names
    the joints (an empty array where it has no point or misses a joint).
    """
    if not msg.points:
        return np.empty(0)
    point = msg.points[0]
    values = np.asarray(point.effort if len(point.effort) else point.positions, np.float64)
    names = list(msg.joint_names)
    if names and spec.action_dim == len(spec.joints) and values.size == len(names):
        where = {n: i for i, n in enumerate(names)}
        if not all(j in where for j in spec.joints):
            return np.empty(0)
        return values[[where[j] for j in spec.joints]]
    return values


OTHER_JOINTS = 'names none of the configured joints'
"""Why a JointState message is no state at all: another driver's joints (a gripper beside an arm).
"""


class JointMerger:
    """
    The latest value of every configured joint.

    From JointState messages that each carry some of them.

    Drivers split a robot's joints over several publishers on one topic (an arm and its gripper),
    and some publish a joint only when it changes. Every message that names a configured joint
    updates those joints; it makes a state when every joint's fields are at most ``max_age_ns``
    older than it (header stamps). A message naming none of them is :data:`OTHER_JOINTS`; each
    message's own values win, so one driver that publishes every joint makes exactly the states it
    published. Effort rides along per joint, but only on messages that carry effort (the sim's
    first state of an episode carries none, which marks the episode start).
    """

    def __init__(self, spec: StateSpec, max_age_ns: int) -> None:
        """No joint heard yet."""
        n = len(spec.joints)
        self.spec, self.max_age_ns = spec, int(max_age_ns)
        self.values = {f: np.full(n, np.nan) for f in (*spec.fields, 'effort')}
        self.stamps = {f: np.full(n, np.iinfo(np.int64).min) for f in self.values}
        self._where: dict[tuple[str, ...], tuple[np.ndarray, np.ndarray] | str] = {}
        self._per_joint = spec.action_dim == n

    def _index(self, names: tuple[str, ...]) -> tuple[np.ndarray, np.ndarray] | str:
        """
        Return where a message names the configured joints, or why it cannot be used.

        (indices in the message, indices among the configured joints); cached per name list.
        """
        if names not in self._where:
            twice = sorted({j for j in self.spec.joints if names.count(j) > 1})
            ours = {j: k for k, j in enumerate(self.spec.joints)}
            hits = [(i, ours[n]) for i, n in enumerate(names) if n in ours]
            if twice:
                self._where[names] = (
                    f'joint_states names joint(s) {twice} more than once: {list(names)}'
                )
            elif not hits:
                self._where[names] = OTHER_JOINTS
            else:
                self._where[names] = (
                    np.array([h[0] for h in hits], np.intp),
                    np.array([h[1] for h in hits], np.intp),
                )
        return self._where[names]

    def update(self, names: Sequence[str], position: Any, velocity: Any, effort: Any,
               stamp_ns: int) -> tuple[np.ndarray | None, np.ndarray, str]:
        """
        Take one message: the state it completes, its action, and why no state.

        Returns (the state or None, the action its effort carries, '' or the reason).
        """
        names = tuple(names)
        where = self._index(names)
        raw_effort = np.asarray(effort, np.float64).reshape(-1)
        if isinstance(where, str):
            return None, raw_effort, where
        at, joint = where
        given = {'position': position, 'velocity': velocity, 'effort': effort}
        arrays = {f: np.asarray(given[f], np.float64).reshape(-1) for f in self.values}
        for f in self.spec.fields:
            if arrays[f].size not in (0, len(names)):
                return (
                    None,
                    raw_effort,
                    (
                        f'joint_states has {arrays[f].size} {f} value(s) for {len(names)} joint '
                        'name(s)'
                    ),
                )
        for f, values in arrays.items():
            if values.size == len(names):
                self.values[f][joint] = values[at]
                self.stamps[f][joint] = stamp_ns
        action = raw_effort
        if self._per_joint and raw_effort.size:
            action = self._fresh('effort', stamp_ns)
            action = np.empty(0) if action is None else action
        parts = [self._fresh(f, stamp_ns) for f in self.spec.fields]
        stale = [f for f, part in zip(self.spec.fields, parts) if part is None]
        if stale:
            late = ~self._is_fresh(stale[0], stamp_ns)
            never = late & (self.stamps[stale[0]] == np.iinfo(np.int64).min)
            if never.any():
                why = (f'joint(s) {[self.spec.joints[k] for k in np.flatnonzero(never)]} absent:'
                       f' no message so far has a {stale[0]} for them (the state waits for them)')
            else:
                why = (f'joint(s) {[self.spec.joints[k] for k in np.flatnonzero(late)]} without a'
                       f' {stale[0]} within topics.joint_max_age of the message (the state waits'
                       ' for them)')
            return (
                None,
                action,
                why,
            )
        return np.concatenate(parts), action, ''

    def _fresh(self, f: str, stamp_ns: int) -> np.ndarray | None:
        """Field ``f`` of every joint when none is older than the age limit, else None."""
        return self.values[f].copy() if self._is_fresh(f, stamp_ns).all() else None

    def _is_fresh(self, f: str, stamp_ns: int) -> np.ndarray:
        """
        Per joint, whether field ``f`` was heard within the age limit of ``stamp_ns``.

        Either side: stamps of another publisher may lead, and a value from before a clock reset is
        not fresh.
        """
        heard = self.stamps[f] > np.iinfo(np.int64).min
        return heard & (np.abs(self.stamps[f].astype(np.float64) - stamp_ns) <= self.max_age_ns)


def joint_state_fields(
    state: np.ndarray, spec: StateSpec
) -> tuple[list[str], np.ndarray, np.ndarray]:
    """(name, position, velocity) of the JointState that carries a raw state."""
    state = np.asarray(state, np.float64).reshape(-1)
    if state.size != spec.state_dim:
        raise BagError(f'state has {state.size} values, the joint mapping needs {spec.state_dim}')
    n = len(spec.joints)
    part = {f: state[i * n:(i + 1) * n].copy() for i, f in enumerate(spec.fields)}
    return list(spec.joints), part['position'], part.get('velocity', np.empty(0))
