"""One small interface over the pendulum and the LQR, so data generation serves both."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Callable

import numpy as np

from poem_ros.envs.lqr import LQRParams, lqr_step
from poem_ros.envs.pendulum import PendulumParams, Policy, energy_swingup_policy, pendulum_step

__all__ = ['System', 'pendulum_system', 'lqr_system', 'as_system', 'make_system', 'random_policy',
           'noisy_linear_policy', 'zero_policy', 'behaviour_policy', 'sweep_levels']

StepFn = Callable[[np.ndarray, np.ndarray], tuple[np.ndarray, np.ndarray]]


@dataclass(frozen=True)
class System:
    """A batch simulator: ``step(states (n, ds), actions (n, da)) -> (next (n, ds), reward (n,))``.

    ``action_low``/``action_high`` are (da,) arrays, ±inf where actions are unbounded (LQR).
    """

    name: str
    state_dim: int
    action_dim: int
    action_low: np.ndarray
    action_high: np.ndarray
    step_fn: StepFn
    params: Any = None

    def step(self, states: np.ndarray, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Advance every row one step."""
        return self.step_fn(states, actions)

    @property
    def bounded(self) -> bool:
        """Whether every action component has finite limits."""
        return bool(np.all(np.isfinite(self.action_low)) and np.all(np.isfinite(self.action_high)))

    def clip_actions(self, actions: np.ndarray) -> np.ndarray:
        """Actions (n, da) clipped to the limits: the action the system really applies."""
        a = np.asarray(actions, dtype=np.float64).reshape(-1, self.action_dim)
        return np.clip(a, self.action_low, self.action_high)


def pendulum_system(params: PendulumParams | None = None) -> System:
    """The Pendulum-v1 system (state (θ, θ̇), torque limited to ±max_torque)."""
    p = params or PendulumParams()
    return System('pendulum', 2, 1, np.array([-p.max_torque]), np.array([p.max_torque]),
                  lambda s, a: pendulum_step(p, s, a), p)


def lqr_system(params: LQRParams) -> System:
    """The linear-quadratic system, unbounded actions."""
    da = params.action_dim
    return System('lqr', params.state_dim, da, np.full(da, -np.inf), np.full(da, np.inf),
                  lambda x, u: lqr_step(params, x, u), params)


def as_system(obj: System | PendulumParams | LQRParams) -> System:
    """Accept a System or the parameters of one."""
    if isinstance(obj, System):
        return obj
    if isinstance(obj, PendulumParams):
        return pendulum_system(obj)
    if isinstance(obj, LQRParams):
        return lqr_system(obj)
    raise TypeError(f'expected a System, PendulumParams or LQRParams, got {type(obj).__name__}')


def make_system(cfg: dict[str, Any]) -> System:
    """The system that ``cfg['system']['name']`` names ('pendulum' or 'lqr')."""
    name = cfg['system']['name']
    if name == 'pendulum':
        return pendulum_system(PendulumParams.from_config(cfg))
    if name == 'lqr':
        return lqr_system(LQRParams.from_config(cfg))
    raise ValueError(f"system.name must be 'pendulum' or 'lqr', got {name!r}")


def random_policy(system: System, rng: np.random.Generator, std: float) -> Policy:
    """Uniform actions in the limits; N(0, std²) per component where the limits are infinite."""
    def policy(states: np.ndarray) -> np.ndarray:
        """Ignore the states and draw one action per row."""
        n = np.asarray(states).reshape(-1, system.state_dim).shape[0]
        if system.bounded:
            return rng.uniform(system.action_low, system.action_high, size=(n, system.action_dim))
        return rng.normal(0.0, std, size=(n, system.action_dim))
    return policy


def noisy_linear_policy(system: System, gain: np.ndarray, noise_std: float,
                         rng: np.random.Generator) -> Policy:
    """u = Kx + N(0, noise_std²): a linear behaviour with the exploration the data needs."""
    K = np.asarray(gain, dtype=np.float64).reshape(system.action_dim, system.state_dim)

    def policy(states: np.ndarray) -> np.ndarray:
        """Linear action plus fresh Gaussian noise per row."""
        x = np.asarray(states, dtype=np.float64).reshape(-1, system.state_dim)
        return x @ K.T + rng.normal(0.0, noise_std, size=(x.shape[0], system.action_dim))
    return policy


def zero_policy(system: System) -> Policy:
    """Always u = 0."""
    def policy(states: np.ndarray) -> np.ndarray:
        """Zeros (n, da)."""
        n = np.asarray(states).reshape(-1, system.state_dim).shape[0]
        return np.zeros((n, system.action_dim))
    return policy


def sweep_levels(system: System, count: int) -> np.ndarray:
    """``count`` equally spaced actions (count, da) from the lower to the upper limit: the action
    grid the 'sweep' behaviour cycles through, one level per episode."""
    if not system.bounded:
        raise ValueError(f"behavior 'sweep' needs bounded actions; system {system.name!r} has none")
    return np.linspace(system.action_low, system.action_high, count)


def behaviour_policy(cfg: dict[str, Any], system: System, rng: np.random.Generator,
                     kind: str | None = None) -> Policy:
    """The behaviour of ``cfg['behavior']`` (or ``kind``): random | noisy-linear | energy | zero.

    'random' is uniform in the action limits, or N(0, noise_std²) for unbounded (LQR) actions;
    'noisy-linear' is u = Kx + N(0, noise_std²) with K the row-major 'gain' (da, ds); 'energy' is
    the pendulum's swing-up (pendulum only).
    """
    beh = cfg['behavior']
    kind = kind or beh['kind']
    std = float(beh['noise_std'])
    if kind == 'random':
        return random_policy(system, rng, std)
    if kind == 'noisy-linear':
        return noisy_linear_policy(system, np.asarray(beh['gain'], dtype=np.float64), std, rng)
    if kind == 'energy':
        if not isinstance(system.params, PendulumParams):
            raise ValueError("behavior 'energy' is the pendulum's swing-up; it has no meaning for "
                             f'system {system.name!r}')
        return energy_swingup_policy(system.params)
    if kind == 'zero':
        return zero_policy(system)
    if kind == 'sweep':
        raise ValueError("behavior 'sweep' holds one action level per episode, which only the behaviour node "
                         "can do (it sees episode starts); offline, poem generate --grid gives the same data")
    raise ValueError(f"behavior.kind must be random, noisy-linear, energy or zero, got {kind!r}")
