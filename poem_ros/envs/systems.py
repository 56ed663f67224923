"""
Every system by name: the pendulum and the LQR, and :func:`make_system` for all four.

The pendulum (gymnasium's Pendulum-v1) and the LQR live here; a robot known from its bags in
:mod:`~poem_ros.envs.robot`, a MuJoCo model in :mod:`~poem_ros.envs.mujoco_system`, all behind the
one :class:`~poem_ros.envs.base.System`. Nothing outside this package asks a system for its name to
decide what to do; it asks the system.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, ClassVar, TYPE_CHECKING

import numpy as np
from poem_ros.envs import lqr as lqr_mod
from poem_ros.envs import pendulum as pend
from poem_ros.envs.base import BAG_REWARDS, checked_box, Policy, RewardFn, System
from poem_ros.envs.lqr import InitialStates, lqr_step, LQRParams
from poem_ros.envs.mujoco_system import mujoco_system
from poem_ros.envs.pendulum import (energy_swingup_policy, pendulum_grid, pendulum_step,
                                    PendulumParams)
from poem_ros.envs.robot import robot_system, RobotParams
from poem_ros.envs.settings import ReadsSystemSections, SystemSections
from poem_ros.errors import ConfigError, SingularSystemError, UnstableGainError, UsageError

if TYPE_CHECKING:
    from poem_ros.core.dataset import Transitions

__all__ = [
    'PendulumSystem',
    'LQRSystem',
    'box_grid',
    'pendulum_system',
    'lqr_system',
    'make_system',
    'unread_limits',
]


@dataclass(frozen=True)
class PendulumSystem(System):
    """
    Gymnasium's Pendulum-v1.

    State (θ, θ̇) from one joint's position and velocity, torque within ±max_torque.
    """

    name: ClassVar[str] = 'pendulum'
    state_fields: ClassVar[tuple[str, ...]] = ('position', 'velocity')
    angles: ClassVar[tuple[int, ...]] = (0,)
    score_is_return: ClassVar[bool] = True
    grid_data: ClassVar[bool] = True

    @property
    def joints(self) -> tuple[str, ...]:
        """Return the pendulum's one joint."""
        return ('pendulum_joint',)

    def step(self, states: np.ndarray, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """One Pendulum-v1 step."""
        return pendulum_step(self.params, states, actions)

    def reward(self, states: np.ndarray, actions: np.ndarray) -> np.ndarray:
        """Pendulum-v1's reward."""
        return pend.pendulum_reward(self.params, states, actions)

    def score(self) -> str:
        """Return the return from hanging down over evaluate.steps steps."""
        return f'hanging_down_{self.sections.evaluate.steps}'

    def evaluate(self, policy: Policy) -> dict[str, Any]:
        """Return the return from hanging down, and gymnasium's mean over seeded episodes."""
        ev = self.sections.evaluate
        return {
            self.score(): pend.hanging_down_return(self.params, policy, ev.steps),
            f'gym_mean_{ev.gym_steps}': pend.gym_mean_return(
                policy, ev.gym_episodes, ev.gym_steps, self.params
            ),
        }

    def true_values(self, policy: Policy, states: np.ndarray) -> np.ndarray:
        """Discounted deterministic rollouts of evaluate.value_horizon steps."""
        steps = self.sections.evaluate.value_horizon
        rewards = pend.rollout(self.params, policy, states, steps)['rewards']
        return rewards @ (self.sections.gamma ** np.arange(steps))

    def true_gradient(self, gain: np.ndarray, s0: np.ndarray) -> np.ndarray:
        """
        ∇J by central differences of discounted deterministic rollouts.

        Rollouts of u = limit·tanh(Ks/limit).
        """
        eps, steps = self.sections.gradcheck.fd_eps, self.sections.gradcheck.rollout_steps
        disc = self.sections.gamma ** np.arange(steps)
        limit = self.params.max_torque

        def j(theta: np.ndarray) -> float:
            """Discounted mean return of the bounded linear policy with parameters ``theta``."""
            def policy(s: np.ndarray) -> np.ndarray:
                """Return the bounded linear action limit·tanh(θᵀs / limit)."""
                return limit * np.tanh((s @ theta.reshape(1, -1).T) / limit)
            return float((pend.rollout(self.params, policy, s0, steps)['rewards'] @ disc).mean())

        basis = np.eye(gain.size)
        return np.array([(j(gain + eps * e) - j(gain - eps * e)) / (2 * eps) for e in basis])

    def showcase(self, policy: Policy) -> dict[str, Any]:
        """
        Return the rollout from hanging down over evaluate.steps steps.

        θ wrapped so 0 is upright.
        """
        steps = self.sections.evaluate.steps
        tr = pend.rollout(self.params, policy, np.array([[np.pi, 0.0]]), steps)
        return {
            'time': np.arange(steps + 1) * self.params.dt,
            'angle': pend.wrap_angle(tr['states'][0, :, 0]),
            'action': tr['actions'][0, :, 0],
            'return': float(tr['rewards'].sum()),
            'title': (
                f"from hanging down: return {float(tr['rewards'].sum()):.1f} over {steps} steps"
            ),
        }

    def state_box(self) -> tuple[np.ndarray, np.ndarray]:
        """Every angle, every speed up to ±max_speed."""
        return np.array([-np.pi, -self.params.max_speed]), np.array([np.pi, self.params.max_speed])

    def demo_box(self) -> tuple[np.ndarray, np.ndarray]:
        """Return a swing-up starts near hanging rest: θ within π ± 0.3, θ̇ within ± 0.3."""
        return np.array([np.pi - 0.3, -0.3]), np.array([np.pi + 0.3, 0.3])

    def grid(self, shape: tuple[int, ...]) -> Transitions:
        """
        Return the thesis's uniform grid, one step each.

        Angles × velocities × torques.
        """
        if len(shape) != 3:
            raise UsageError(
                f'grid needs three sizes (angles, velocities, actions), got {list(shape)}'
            )
        return pendulum_grid(self.params, tuple(shape))

    def swing_up_policy(self) -> Policy:
        """Energy pumping with an LQR balance near upright."""
        return energy_swingup_policy(self.params)


@dataclass(frozen=True)
class LQRSystem(System):
    """
    x' = Ax + Bu, r = -(xᵀQx + uᵀRu).

    Positions only, unbounded actions, values and gradients in closed form.
    """

    name: ClassVar[str] = 'lqr'
    model_score: ClassVar[str] = 'J_hat'

    def step(self, states: np.ndarray, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """One unclipped linear step."""
        return lqr_step(self.params, states, actions)

    def score(self) -> str:
        """Return the closed-form expected return."""
        return 'J_true'

    def initial_states(self) -> InitialStates:
        """µ0 of the truth; 'data' starts fall back to the configured box."""
        init, data = self.sections.initial_state, self.sections.data
        if init.kind == 'data':
            return InitialStates('uniform', low=np.asarray(data.initial_low),
                                 high=np.asarray(data.initial_high))
        if init.kind == 'fixed':
            return InitialStates(
                'fixed', points=np.asarray(init.value, np.float64).reshape(-1, self.state_dim)
            )
        return InitialStates('uniform', low=np.asarray(init.low), high=np.asarray(init.high))

    def evaluate(self, policy: Policy) -> dict[str, Any]:
        """J of the policy (closed form for a linear gain, Monte Carlo otherwise) beside J*."""
        init, gamma = self.initial_states(), self.sections.gamma
        try:
            k_opt, _ = lqr_mod.optimal_gain(self.params, gamma)
        except np.linalg.LinAlgError as exc:
            raise SingularSystemError(
                'singular or unsolvable Riccati equation, so J* does not exist (is (A, B) '
                f'stabilisable?): {exc}'
            ) from None
        j_star = lqr_mod.expected_return(self.params, k_opt, gamma, init)
        gain = lqr_mod.linear_gain_of(policy, self.state_dim)
        out: dict[str, Any] = {'J_star': j_star}
        if gain is not None:
            out['gain'] = gain.reshape(-1).tolist()
            try:
                out['J_true'] = lqr_mod.expected_return(self.params, gain, gamma, init)
                out['stable'] = True
            except UnstableGainError:
                out['J_true'] = float('-inf')
                out['stable'] = False
        else:
            starts = init.sample(np.random.default_rng(0), 4000)
            out['J_true'] = float(
                lqr_mod.rollout_values(self.params, policy, starts, gamma).mean()
            )
            out['stable'] = bool(np.isfinite(out['J_true']))
        out['relative_gap'] = (
            (j_star - out['J_true']) / abs(j_star) if np.isfinite(out['J_true']) else float('inf')
        )
        return out

    def true_values(self, policy: Policy, states: np.ndarray) -> np.ndarray:
        """−xᵀPx for a linear gain, discounted rollouts otherwise."""
        gain, gamma = lqr_mod.linear_gain_of(policy, self.state_dim), self.sections.gamma
        if gain is not None:
            p = lqr_mod.policy_value_matrix(self.params, gain, gamma)
            return -np.einsum('ni,ij,nj->n', states, p, states)
        return lqr_mod.rollout_values(self.params, policy, states, gamma)

    def true_gradient(self, gain: np.ndarray, s0: np.ndarray) -> np.ndarray | None:
        """
        dJ/dK in closed form under µ0.

        A diagonal gain when the parameters are one per state.
        """
        ds, da = self.state_dim, self.action_dim
        diagonal = gain.size == ds == da
        k = np.diag(gain) if diagonal else gain.reshape(da, ds)
        try:
            truth = lqr_mod.expected_return_gradient(
                self.params, k, self.sections.gamma, self.initial_states()
            )
        except UnstableGainError:
            return None
        return np.diag(truth) if diagonal else truth.reshape(-1)

    def gradcheck_structure(self) -> tuple[str, bool]:
        """Diagonal gains when gradcheck draws one parameter per state, unbounded."""
        diagonal = len(self.sections.gradcheck.gain_mean) == self.state_dim == self.action_dim
        return ('diagonal' if diagonal else 'full'), False

    def start_box(self) -> tuple[np.ndarray, np.ndarray]:
        """
        initial_state's box when µ0 is uniform (episodes start where J is measured).

        Else data's.
        """
        init = self.sections.initial_state
        if init.kind == 'uniform':
            return checked_box(self, init.low, init.high)
        return super().start_box()


def box_grid(low: np.ndarray, high: np.ndarray, per_axis: int) -> np.ndarray:
    """Every point of a ``per_axis``-point grid over the box [low, high], (per_axis ** ds, ds)."""
    mesh = np.meshgrid(
        *[np.linspace(lo, hi, per_axis) for lo, hi in zip(low, high)], indexing='ij'
    )
    return np.stack([m.reshape(-1) for m in mesh], axis=1)


def pendulum_system(params: PendulumParams | None = None,
                    sections: SystemSections | None = None) -> PendulumSystem:
    """Return the Pendulum-v1 system (state (θ, θ̇), torque limited to ±max_torque)."""
    p = params or PendulumParams()
    return PendulumSystem(2, 1, np.array([-p.max_torque]), np.array([p.max_torque]), p,
                          sections or SystemSections())


def lqr_system(params: LQRParams, sections: SystemSections | None = None) -> LQRSystem:
    """Return the linear-quadratic system, unbounded actions."""
    da = params.action_dim
    return LQRSystem(params.state_dim, da, np.full(da, -np.inf), np.full(da, np.inf), params,
                     sections or SystemSections())


_FACTORIES: dict[str, Callable[[SystemSections], System]] = {
    'pendulum': lambda s: pendulum_system(PendulumParams.from_config(s.system), s),
    'lqr': lambda s: lqr_system(LQRParams.from_config(s.system), s),
    'robot': lambda s: robot_system(
        RobotParams.from_config(s.system), s.system.action_low, s.system.action_high, s
    ),
    'mujoco': lambda s: mujoco_system(s.system, s),
}


def make_system(reads: ReadsSystemSections) -> System:
    """
    Return the system that ``reads.system`` describes, built once from the sections it reads.

    ``reads``: a Setup, or a :class:`~poem_ros.envs.settings.SystemSections` of its own.
    """
    sections = reads if isinstance(reads, SystemSections) else SystemSections.of(reads)
    return _FACTORIES[sections.system.name](sections)


def _pendulum_reward(system: System) -> RewardFn:
    """Return Pendulum-v1's reward on a 2-D state, the constants from the system's section."""
    if system.state_dim != 2 or system.action_dim != 1:
        raise ConfigError(
            'the pendulum reward needs a 2-D state (θ, θ̇), the system has'
            f' {system.state_dim}'
        )
    params = PendulumParams.from_config(system.sections.system)
    return lambda s, a: pend.pendulum_reward(params, s, a)


def _quadratic_reward(system: System) -> RewardFn:
    """Return −(xᵀQx + uᵀRu) with system.Q and system.R (row-major)."""
    ds, da = system.state_dim, system.action_dim
    sysc = system.sections.system
    if len(sysc.Q) != ds * ds or len(sysc.R) != da * da:
        raise ConfigError(
            f'the quadratic reward needs system.Q with {ds * ds} and system.R with '
            f'{da * da} numbers (row-major)'
        )
    params = LQRParams(
        np.eye(ds),
        np.zeros((ds, da)),
        np.reshape(sysc.Q, (ds, ds)),
        np.reshape(sysc.R, (da, da)),
    )
    return lambda s, a: lqr_step(params, s, a)[1]


BAG_REWARDS.update(pendulum=_pendulum_reward, quadratic=_quadratic_reward)


ROBOT_LIMITS = ('action_low', 'action_high', 'state_low', 'state_high')
"""Keys only ``system.name: robot`` reads; every other system has its own limits."""


def unread_limits(reads: ReadsSystemSections) -> str | None:
    """
    Return one line naming the robot-only limit keys that are set but not read, or None.

    A MuJoCo model takes its command limits from its actuators' ctrlrange and its state box from
    its joint ranges; the pendulum and the LQR have their own. Set and ignored, such a key would
    mislead whoever reads the config.
    """
    system = reads.system
    if system.name == 'robot':
        return None
    given = [f'system.{k}' for k in ROBOT_LIMITS if getattr(system, k)]
    if not given:
        return None
    built = make_system(reads)
    return (f"{', '.join(given)} set but not read by system.name {system.name}: its commands"
            f' are limited to {np.round(built.action_low, 4).tolist()} …'
            f" {np.round(built.action_high, 4).tolist()} (for MuJoCo the actuators' ctrlrange)"
            ' and its state box is its own (the joint ranges); remove them or use system.name'
            ' robot')
