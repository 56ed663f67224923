"""
A robot known from its bags only: its joints, state fields, command limits and a quadratic reward.

No simulator and no ground truth (:class:`~poem_ros.errors.NoGroundTruthError`): a learned actor
is judged on the robot or in a simulator of it. MuJoCo models reuse its reward
(:func:`robot_reward`).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, ClassVar, TYPE_CHECKING

import numpy as np
from poem_ros.envs import pendulum as pend
from poem_ros.envs.base import System
from poem_ros.envs.settings import SystemSections
from poem_ros.errors import ConfigError, NoGroundTruthError, UsageError

if TYPE_CHECKING:
    from poem_ros.envs.base import Policy
    from poem_ros.envs.settings import SystemSettings

__all__ = ['RobotParams', 'RobotSystem', 'robot_reward', 'robot_system']

_NO_TRUTH = (
    "system 'robot' has no ground truth: a learned actor is judged on the robot (poem demo, the"
    ' policy server) or in a simulator of it (a MuJoCo model: config/robot_mujoco.yaml)'
)
_NO_SIMULATOR = (
    "system 'robot' has no simulator to step: learn from its bags (poem fit BAG) and judge actors"
    ' on the robot (poem demo, the policy server); a MuJoCo model of the robot is a simulator and'
    ' a truth (system.name mujoco, system.model, system.task quadratic, system.frame_skip:'
    ' config/robot_mujoco.yaml)'
)


@dataclass(frozen=True)
class RobotParams:
    """
    A robot described by its joints.

    State = each of ``fields`` over every joint, in joint order.
    """

    joints: tuple[str, ...]
    fields: tuple[str, ...]
    angle_joints: tuple[str, ...]
    dt: float
    state_low: np.ndarray
    state_high: np.ndarray
    target: np.ndarray
    state_weights: np.ndarray
    action_weights: np.ndarray

    @classmethod
    def from_config(cls, r: SystemSettings) -> RobotParams:
        """
        Return the robot of the ``system`` section (checked by the settings).

        With the reward's defaults filled in.
        """
        return cls.for_joints(
            r, tuple(r.joints), tuple(r.angle_joints), tuple(r.state_fields), len(r.action_low)
        )

    @classmethod
    def for_joints(
        cls,
        r: SystemSettings,
        joints: tuple[str, ...],
        angle_joints: tuple[str, ...],
        fields: tuple[str, ...] = ('position', 'velocity'),
        action_dim: int | None = None,
    ) -> RobotParams:
        """
        Return these joints with the reward of the ``system`` section, checked against the sizes.

        Target 0, weight 1 on positions and 0.1 on the rest, 0.001 on actions where not given.
        """
        n = len(joints)
        ds, da = n * len(fields), len(r.action_low) if action_dim is None else action_dim
        weights = np.concatenate([np.full(n, 1.0 if f == 'position' else 0.1) for f in fields])
        for key, size in (
            ('reward_target', ds),
            ('reward_state_weights', ds),
            ('reward_action_weights', da),
        ):
            if len(getattr(r, key)) not in (0, size):
                raise ConfigError(
                    f'system.{key} needs {size} numbers (or none), got {len(getattr(r, key))}'
                )
        return cls(
            joints,
            fields,
            angle_joints,
            r.dt,
            np.asarray(r.state_low, np.float64),
            np.asarray(r.state_high, np.float64),
            np.asarray(r.reward_target or np.zeros(ds), np.float64),
            np.asarray(r.reward_state_weights, np.float64) if r.reward_state_weights else weights,
            np.asarray(r.reward_action_weights or np.full(da, 1e-3), np.float64),
        )

    @property
    def angles(self) -> tuple[int, ...]:
        """State entries that are unbounded angles: the positions of the angle joints."""
        at = self.fields.index('position') * len(self.joints)
        return tuple(at + self.joints.index(j) for j in self.angle_joints)


def robot_reward(params: RobotParams, states: np.ndarray, actions: np.ndarray) -> np.ndarray:
    """Return r = -Σ w (x - target)² - Σ c u², angle entries differenced on the circle."""
    x = np.asarray(states, np.float64).reshape(-1, params.target.size)
    u = np.asarray(actions, np.float64).reshape(-1, params.action_weights.size)
    d = x - params.target
    if params.angles:
        idx = list(params.angles)
        d[:, idx] = pend.wrap_angle(d[:, idx])
    return -(d ** 2 @ params.state_weights) - (u ** 2 @ params.action_weights)


@dataclass(frozen=True)
class RobotSystem(System):
    """Any robot: joints, state fields, command limits, a quadratic reward to a target state."""

    name: ClassVar[str] = 'robot'
    score_is_return: ClassVar[bool] = True

    @property
    def state_fields(self) -> tuple[str, ...]:  # type: ignore[override]
        """Return the configured JointState fields of the state."""
        return self.params.fields

    @property
    def angles(self) -> tuple[int, ...]:  # type: ignore[override]
        """Return the angle joints' position entries."""
        return self.params.angles

    @property
    def joints(self) -> tuple[str, ...]:
        """system.joints."""
        return self.params.joints

    def step(self, states: np.ndarray, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """No simulator: a robot is known from its bags only."""
        raise UsageError(_NO_SIMULATOR)

    def check_simulator(self) -> None:
        """Refuse: a robot is known from its bags only; say what gives a simulator."""
        raise UsageError(_NO_SIMULATOR)

    def reward(self, states: np.ndarray, actions: np.ndarray) -> np.ndarray:
        """Return the quadratic reward to system.reward_target."""
        return robot_reward(self.params, states, actions)

    def score(self) -> str:
        """Return the closed-loop return a recorded episode measures."""
        return 'return'

    def evaluate(self, policy: Policy) -> dict[str, Any]:
        """No ground truth offline."""
        raise NoGroundTruthError(_NO_TRUTH)

    def true_values(self, policy: Policy, states: np.ndarray) -> np.ndarray:
        """No ground truth offline."""
        raise NoGroundTruthError(_NO_TRUTH)

    def true_gradient(self, gain: np.ndarray, s0: np.ndarray) -> np.ndarray | None:
        """No ground truth offline."""
        raise NoGroundTruthError(_NO_TRUTH)

    def state_box(self) -> tuple[np.ndarray, np.ndarray]:
        """system.state_low/high: where an actor is checked before it is served."""
        p = self.params
        if not p.state_low.size:
            raise ConfigError(
                'system robot needs system.state_low and system.state_high (one number per state'
                ' entry): the box of states an actor is checked on before the policy server'
                ' serves it'
            )
        return p.state_low, p.state_high


def robot_system(
    params: RobotParams, action_low: np.ndarray, action_high: np.ndarray,
    sections: SystemSections | None = None,
) -> RobotSystem:
    """Return a robot with its command limits."""
    low, high = np.asarray(action_low, np.float64), np.asarray(action_high, np.float64)
    return RobotSystem(len(params.joints) * len(params.fields), low.size, low, high, params,
                       sections or SystemSections())
