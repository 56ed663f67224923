"""
The behaviours that make logged data: random, noisy linear, noisy expert, zero and sweep actions.

What ``behavior.kind`` names, for ``poem generate`` and the behaviour node alike.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
from poem_ros.envs.base import Policy, System
from poem_ros.errors import ConfigError, UsageError

if TYPE_CHECKING:
    from poem_ros.envs.settings import BehaviorSettings

__all__ = ['random_policy', 'noisy_linear_policy', 'noisy_expert_policy', 'zero_policy',
           'sweep_levels', 'behaviour_policy']


def random_policy(system: System, rng: np.random.Generator, std: float) -> Policy:
    """Uniform actions in the limits; N(0, std²) per component where the limits are infinite."""
    def policy(states: np.ndarray) -> np.ndarray:
        """Ignore the states and draw one action per row."""
        n = np.asarray(states).reshape(-1, system.state_dim).shape[0]
        if system.bounded:
            return rng.uniform(system.action_low, system.action_high, size=(n, system.action_dim))
        return rng.normal(0.0, std, size=(n, system.action_dim))
    return policy


def noisy_linear_policy(
    system: System, gain: np.ndarray, noise_std: float, rng: np.random.Generator
) -> Policy:
    """Return u = Kx + N(0, noise_std²): a linear behaviour with the exploration the data needs."""
    K = np.asarray(gain, dtype=np.float64).reshape(system.action_dim, system.state_dim)

    def policy(states: np.ndarray) -> np.ndarray:
        """Linear action plus fresh Gaussian noise per row."""
        x = np.asarray(states, dtype=np.float64).reshape(-1, system.state_dim)
        return x @ K.T + rng.normal(0.0, noise_std, size=(x.shape[0], system.action_dim))
    return policy


def noisy_expert_policy(system: System, expert: Policy, noise_std: float, slip: float,
                        rng: np.random.Generator) -> Policy:
    """
    Return a person's demonstrations.

    The expert's action plus N(0, noise_std²), and on a ``slip`` fraction of rows a uniform random
    action instead.
    """
    explore = random_policy(system, rng, noise_std)

    def policy(states: np.ndarray) -> np.ndarray:
        """Noisy expert actions, some rows replaced by random ones."""
        u = expert(states)
        u = u + rng.normal(0.0, noise_std, size=u.shape)
        slipped = rng.random(u.shape[0]) < slip
        return np.where(slipped[:, None], explore(states), u)
    return policy


def zero_policy(system: System) -> Policy:
    """Return always u = 0."""
    def policy(states: np.ndarray) -> np.ndarray:
        """Zeros (n, da)."""
        n = np.asarray(states).reshape(-1, system.state_dim).shape[0]
        return np.zeros((n, system.action_dim))
    return policy


def sweep_levels(system: System, count: int) -> np.ndarray:
    """
    ``count`` equally spaced actions (count, da) from the lower to the upper limit.

    The action grid the 'sweep' behaviour cycles through, one level per episode.
    """
    if not system.bounded:
        raise ConfigError(
            f"behavior 'sweep' needs bounded actions; system {system.name!r} has none"
        )
    return np.linspace(system.action_low, system.action_high, count)


def behaviour_policy(
    beh: BehaviorSettings, system: System, rng: np.random.Generator, kind: str | None = None
) -> Policy:
    """
    Return the behaviour the ``behavior`` section names (or ``kind``), with its noise.

    Random | noisy-linear | energy | noisy-energy | zero.

    'random' is uniform in the action limits, or N(0, noise_std²) for unbounded (LQR) actions;
    'noisy-linear' is u = Kx + N(0, noise_std²) with K the row-major 'gain' (da, ds); 'energy' is
    the system's scripted swing-up (pendulum only).
    """
    kind = kind or beh.kind
    if kind == 'random':
        return random_policy(system, rng, beh.noise_std)
    if kind == 'noisy-linear':
        return noisy_linear_policy(
            system, np.asarray(beh.gain, dtype=np.float64), beh.noise_std, rng
        )
    if kind == 'energy':
        return system.swing_up_policy()
    if kind == 'noisy-energy':
        return noisy_expert_policy(system, system.swing_up_policy(), beh.noise_std, beh.slip, rng)
    if kind == 'mixed':
        raise UsageError(
            "behavior 'mixed' is a dataset of several behaviours' episodes, which poem generate"
            ' makes; a behaviour node runs one behaviour (run one node per behaviour and record'
            ' them all)'
        )
    if kind == 'zero':
        return zero_policy(system)
    if kind == 'sweep':
        raise UsageError(
            "behavior 'sweep' holds one action level per episode, which only the behaviour node "
            'can do (it sees episode starts); offline, poem generate --grid gives the same data'
        )
    raise UsageError(
        f'behavior.kind must be random, noisy-linear, energy, noisy-energy or zero, got {kind!r}'
    )
