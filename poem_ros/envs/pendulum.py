"""
Gymnasium Pendulum-v1 dynamics, vectorised in numpy: the thesis's grid and evaluation protocol.

The state is the raw (θ, θ̇) with θ = 0 upright; like gymnasium, θ is not wrapped by the step.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, TYPE_CHECKING

import numpy as np
from poem_ros.core.dataset import Transitions
import scipy.linalg

if TYPE_CHECKING:
    from poem_ros.envs.base import Policy
    from poem_ros.envs.settings import SystemSettings

__all__ = ['PendulumParams', 'wrap_angle', 'pendulum_reward', 'pendulum_step',
           'pendulum_grid', 'rollout', 'hanging_down_return', 'gym_mean_return', 'make_gym_env',
           'balance_gain', 'energy_swingup_policy']


@dataclass(frozen=True)
class PendulumParams:
    """Physical constants of Pendulum-v1 (defaults equal gymnasium's)."""

    dt: float = 0.05
    g: float = 10.0
    m: float = 1.0
    l: float = 1.0
    max_torque: float = 2.0
    max_speed: float = 8.0

    @staticmethod
    def from_config(s: SystemSettings) -> PendulumParams:
        """Read the constants from the ``system`` section so the sim and the learner agree."""
        return PendulumParams(dt=float(s.dt), g=float(s.g), m=float(s.m), l=float(s.l),
                              max_torque=float(s.max_torque), max_speed=float(s.max_speed))


def _gym_angle_normalize(theta: np.ndarray) -> np.ndarray:
    """Gymnasium's own normalisation to [-π, π), kept bit-identical for the reward."""
    return ((theta + np.pi) % (2 * np.pi)) - np.pi


def wrap_angle(theta: np.ndarray | float) -> np.ndarray:
    """Wrap angles to (-π, π], so hanging down is +π and upright is 0."""
    return -_gym_angle_normalize(-np.asarray(theta, dtype=np.float64))


def _as_batch(states: np.ndarray, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """States as (n, 2) and actions as (n,) float64 arrays."""
    s = np.asarray(states, dtype=np.float64).reshape(-1, 2)
    a = np.asarray(actions, dtype=np.float64).reshape(s.shape[0], -1)[:, 0]
    return s, a


def pendulum_reward(params: PendulumParams, states: np.ndarray, actions: np.ndarray) -> np.ndarray:
    """
    Pendulum-v1 reward -(θ² + 0.1 θ̇² + 0.001 u²), shape (n,).

    θ is normalised and u clipped first.
    """
    s, a = _as_batch(states, actions)
    u = np.clip(a, -params.max_torque, params.max_torque)
    th, thdot = s[:, 0], s[:, 1]
    return -(_gym_angle_normalize(th) ** 2 + 0.1 * thdot ** 2 + 0.001 * u ** 2)


def pendulum_step(params: PendulumParams, states: np.ndarray,
                  actions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """
    One Pendulum-v1 step for a batch.

    (next_states (n, 2), rewards (n,)), exactly as gymnasium.
    """
    s, a = _as_batch(states, actions)
    u = np.clip(a, -params.max_torque, params.max_torque)
    th, thdot = s[:, 0], s[:, 1]
    g, m, l, dt = params.g, params.m, params.l, params.dt
    rewards = -(_gym_angle_normalize(th) ** 2 + 0.1 * thdot ** 2 + 0.001 * u ** 2)
    newthdot = thdot + (3 * g / (2 * l) * np.sin(th) + 3.0 / (m * l ** 2) * u) * dt
    newthdot = np.clip(newthdot, -params.max_speed, params.max_speed)
    newth = th + newthdot * dt
    return np.stack([newth, newthdot], axis=1), rewards


def pendulum_grid(params: PendulumParams, shape: Sequence[int] = (50, 50, 3)) -> Transitions:
    """
    Return the thesis's uniform grid: θ in linspace(-π, π), θ̇ in ±max_speed, u in ±max_torque.

    Every (θ, θ̇, u) is one transition and its own one-step episode (truncated, not terminated).
    """
    n_theta, n_omega, n_action = (int(k) for k in shape)
    theta = np.linspace(-np.pi, np.pi, n_theta)
    omega = np.linspace(-params.max_speed, params.max_speed, n_omega)
    torque = np.linspace(-params.max_torque, params.max_torque, n_action)
    tt, ww, uu = np.meshgrid(theta, omega, torque, indexing='ij')
    states = np.stack([tt.ravel(), ww.ravel()], axis=1)
    actions = uu.reshape(-1, 1)
    next_states, rewards = pendulum_step(params, states, actions)
    n = states.shape[0]
    return Transitions(states, actions, rewards, next_states, np.zeros(n, dtype=bool),
                       np.ones(n, dtype=bool), np.arange(n))


def rollout(params: PendulumParams, policy: Policy, initial_states: np.ndarray,
            steps: int) -> dict[str, np.ndarray]:
    """Deterministic batch rollout: states (n, T+1, 2), actions (n, T, 1), rewards (n, T)."""
    x = np.asarray(initial_states, dtype=np.float64).reshape(-1, 2)
    n = x.shape[0]
    states = np.empty((n, steps + 1, 2))
    actions = np.empty((n, steps, 1))
    rewards = np.empty((n, steps))
    states[:, 0] = x
    for t in range(steps):
        u = np.asarray(policy(x), dtype=np.float64).reshape(n, 1)
        x, r = pendulum_step(params, x, u)
        actions[:, t], rewards[:, t], states[:, t + 1] = u, r, x
    return {'states': states, 'actions': actions, 'rewards': rewards}


def hanging_down_return(params: PendulumParams, policy: Policy, steps: int = 500) -> float:
    """
    Undiscounted return from θ = π, θ̇ = 0 over ``steps`` steps.

    The thesis's learning measure.
    """
    out = rollout(params, policy, np.array([[np.pi, 0.0]]), steps)
    return float(out['rewards'].sum())


def make_gym_env(params: PendulumParams | None = None, max_episode_steps: int = 200) -> Any:
    """
    Return a gymnasium Pendulum-v1 with its constants set from ``params``.

    gymnasium's when None.
    """
    import gymnasium  # heavy; loaded only where gymnasium's own env is built

    p = params or PendulumParams()
    env = gymnasium.make('Pendulum-v1', g=p.g, max_episode_steps=max_episode_steps,
                         disable_env_checker=True)
    raw = env.unwrapped
    raw.dt, raw.m = p.dt, p.m
    setattr(raw, 'l', p.l)  # gymnasium's name for the length
    raw.max_speed, raw.max_torque = p.max_speed, p.max_torque
    return env


def gym_mean_return(policy: Policy, episodes: int = 20, steps: int = 200,
                    params: PendulumParams | None = None) -> float:
    """
    Mean undiscounted return over gymnasium episodes reset with seeds 0..episodes-1.

    Actions come from ``policy`` on the raw state (θ, θ̇), not on the (cos, sin, θ̇) observation.
    """
    env = make_gym_env(params, max_episode_steps=steps)
    returns = np.zeros(episodes)
    try:
        for i in range(episodes):
            env.reset(seed=i)
            for _ in range(steps):
                state = np.asarray(env.unwrapped.state, dtype=np.float64).reshape(1, 2)
                u = np.asarray(policy(state), dtype=np.float64).reshape(1)
                _, r, terminated, truncated, _ = env.step(u)
                returns[i] += float(r)
                if terminated or truncated:
                    break
    finally:
        env.close()
    return float(returns.mean())


def balance_gain(params: PendulumParams, q: tuple[float, float] = (1.0, 0.1),
                 r: float = 0.001) -> np.ndarray:
    """Discrete LQR gain (1, 2) of the step linearised at upright, for u = K (θ, θ̇)."""
    a = 3 * params.g / (2 * params.l)
    b = 3.0 / (params.m * params.l ** 2)
    dt = params.dt
    A = np.array([[1.0 + a * dt * dt, dt], [a * dt, 1.0]])
    B = np.array([[b * dt * dt], [b * dt]])
    Q = np.diag(np.asarray(q, dtype=np.float64))
    R = np.array([[r]])
    P = scipy.linalg.solve_discrete_are(A, B, Q, R)
    return -np.linalg.solve(R + B.T @ P @ B, B.T @ P @ A)


def energy_swingup_policy(params: PendulumParams, gain: float = 1.0,
                          balance_angle: float = 0.6) -> Policy:
    """
    Energy-pumping swing-up with an LQR balance within ``balance_angle`` rad of upright.

    Far from upright the torque is ``gain·(E* − E)·sign(θ̇)`` (sign(0) = +1, so it leaves the
    hanging rest), which raises the energy to the upright value; near upright the linear gain takes
    over. Both are clipped to ±max_torque.
    """
    K = balance_gain(params)
    inertia = params.m * params.l ** 2 / 3.0
    mgl2 = params.m * params.g * params.l / 2.0

    def policy(states: np.ndarray) -> np.ndarray:
        """(n, 2) raw states to (n, 1) torques."""
        s = np.asarray(states, dtype=np.float64).reshape(-1, 2)
        th, thdot = wrap_angle(s[:, 0]), s[:, 1]
        energy = 0.5 * inertia * thdot ** 2 + mgl2 * np.cos(th)
        direction = np.where(thdot >= 0.0, 1.0, -1.0)
        pump = gain * (mgl2 - energy) * direction
        balance = (np.stack([th, thdot], axis=1) @ K.T)[:, 0]
        u = np.where(np.abs(th) < balance_angle, balance, pump)
        return np.clip(u, -params.max_torque, params.max_torque).reshape(-1, 1)

    return policy
