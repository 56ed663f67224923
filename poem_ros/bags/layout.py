"""The topic layout of poem_ros in one place: names, message types, and state <-> JointState.

The sim node, the recorder, the bag writer and the reader all take topic names and the mapping
between a raw state vector and a ``sensor_msgs/JointState`` from here, so they cannot disagree.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from enum import IntEnum
from typing import TYPE_CHECKING

import numpy as np
from rosbags.typesys import Stores, get_typestore

from poem_ros.envs.systems import make_system
from poem_ros.errors import BagError, ConfigError

if TYPE_CHECKING:
    from collections.abc import Sequence

    from rosbags.typesys.store import Typestore

    from poem_ros.settings import Setup

__all__ = ['JOINT_STATE_TYPE', 'COMMAND_TYPE', 'REWARD_TYPE', 'EPISODE_TYPE', 'EpisodeEvent',
           'TopicNames', 'StateSpec', 'typestore', 'namespace', 'topic_names', 'default_joints',
           'state_spec', 'joint_index', 'state_from_joint_state', 'action_from_effort',
           'joint_state_fields']

JOINT_STATE_TYPE = 'sensor_msgs/msg/JointState'
COMMAND_TYPE = 'std_msgs/msg/Float64MultiArray'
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

    def types(self) -> dict[str, str]:
        """Topic name -> message type name, in publishing order."""
        return {self.joint_states: JOINT_STATE_TYPE, self.commands: COMMAND_TYPE,
                self.reward: REWARD_TYPE, self.episode: EPISODE_TYPE}


@dataclass(frozen=True)
class StateSpec:
    """Which JointState joints make the raw state (positions, then velocities) and the action size."""

    joints: tuple[str, ...]
    use_velocity: bool
    action_dim: int

    @property
    def state_dim(self) -> int:
        """Length of the raw state vector."""
        return len(self.joints) * (2 if self.use_velocity else 1)


@functools.cache
def typestore() -> Typestore:
    """The ROS 2 Jazzy message types (built once; rosbags needs them to serialise)."""
    return get_typestore(Stores.ROS2_JAZZY)


def namespace(cfg: Setup) -> str:
    """``topics.namespace`` or ``/<system.name>``, as an absolute name without a trailing slash."""
    ns = cfg.topics.namespace or cfg.system.name
    return '/' + ns.strip('/')


def _join(ns: str, name: str) -> str:
    """A topic name under a namespace; an absolute name (leading '/') is kept as it is."""
    if name.startswith('/'):
        return name
    return ns.rstrip('/') + '/' + name.strip('/')


def topic_names(cfg: Setup) -> TopicNames:
    """The four layout topics for a config."""
    ns, t = namespace(cfg), cfg.topics
    return TopicNames(namespace=ns, joint_states=_join(ns, t.joint_states),
                      commands=_join(ns, t.commands), reward=_join(ns, t.reward),
                      episode=_join(ns, t.episode))


def default_joints(cfg: Setup) -> tuple[str, ...]:
    """Joint names when ``topics.joints`` is empty: the system's own (the pendulum's joint, x1..xn for the LQR)."""
    return make_system(cfg).joints


def state_spec(cfg: Setup) -> StateSpec:
    """The state mapping of a config, checked against the system's state dimension."""
    system = make_system(cfg)
    ds, da = system.state_dim, system.action_dim
    joints = tuple(cfg.topics.joints) or system.joints
    spec = StateSpec(joints=joints, use_velocity='velocity' in system.state_fields, action_dim=da)
    if len(set(joints)) != len(joints):
        raise ConfigError(f'topics.joints names a joint twice: {list(joints)}')
    if spec.state_dim != ds:
        per = 'position and velocity' if spec.use_velocity else 'position'
        raise ConfigError(f"topics.joints names {len(joints)} joint(s) ({per} each) but system "
                          f"'{cfg.system.name}' has state_dim {ds}")
    return spec


def joint_index(names: Sequence[str], spec: StateSpec) -> np.ndarray:
    """Indices of the spec's joints in a message's ``name`` list (extra joints are ignored; a joint of the spec
    named twice makes the message ambiguous, so it is refused)."""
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
                           spec: StateSpec, index: np.ndarray | None = None) -> np.ndarray:
    """Raw state = positions ++ (velocities) of the spec's joints, looked up by name."""
    idx = joint_index(names, spec) if index is None else index
    position, velocity = np.asarray(position, np.float64), np.asarray(velocity, np.float64)
    if position.shape != (len(names),):
        raise BagError(f'joint_states has {position.size} position(s) for {len(names)} joint name(s)')
    if not spec.use_velocity:
        return position[idx]
    if velocity.shape != (len(names),):
        raise BagError(f'joint_states has {velocity.size} velocity(ies) for {len(names)} joint name(s)')
    return np.concatenate([position[idx], velocity[idx]])


def action_from_effort(names: Sequence[str], effort: np.ndarray, spec: StateSpec,
                       index: np.ndarray | None = None) -> np.ndarray:
    """The action a JointState's effort carries: per-joint efforts picked by name when one
    actuator per spec joint, else the effort as it is (the caller checks its length)."""
    effort = np.asarray(effort, np.float64)
    if effort.size and spec.action_dim == len(spec.joints) and effort.size == len(names):
        return effort[joint_index(names, spec) if index is None else index]
    return effort


def joint_state_fields(state: np.ndarray, spec: StateSpec) -> tuple[list[str], np.ndarray, np.ndarray]:
    """(name, position, velocity) of the JointState that carries a raw state."""
    state = np.asarray(state, np.float64).reshape(-1)
    if state.size != spec.state_dim:
        raise BagError(f'state has {state.size} values, the joint mapping needs {spec.state_dim}')
    n = len(spec.joints)
    velocity = state[n:].copy() if spec.use_velocity else np.empty(0)
    return list(spec.joints), state[:n].copy(), velocity
