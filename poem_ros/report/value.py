"""Value prediction against the truth (`poem value`, thesis Figures 5.3, 5.5, 5.7).

The configured behaviour gain, or the actor of a finished run, is evaluated by POEM on the given data
and by the truth on a grid over the initial-state box: LQR in closed form (rollouts for a nonlinear
actor), the pendulum by deterministic rollouts. V̂ is the mean over the guard.ensemble mixtures, the
models `poem fit` learns from.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch
from torch import nn

from poem_ros.config import system_dims
from poem_ros.core.dataset import Transitions
from poem_ros.core.policies import LinearActor
from poem_ros.envs.lqr import LQRParams, policy_value_matrix
from poem_ros.envs.pendulum import PendulumParams, rollout
from poem_ros.pipeline import action_limits, fit_ensemble, objective_for
from poem_ros.report.evaluation import linear_gain_of, lqr_rollout_values, numpy_policy

__all__ = ['state_grid', 'behaviour_actor', 'true_values', 'value_prediction']


def state_grid(cfg: dict[str, Any], points: int) -> np.ndarray:
    """A points × points grid over the initial-state box (2-D states)."""
    init = cfg['initial_state']
    low, high = np.asarray(init['low']), np.asarray(init['high'])
    if init['kind'] != 'uniform':
        low, high = np.asarray(cfg['data']['initial_low']), np.asarray(cfg['data']['initial_high'])
    axes = [np.linspace(lo, hi, points) for lo, hi in zip(low, high)]
    mesh = np.meshgrid(*axes, indexing='ij')
    return np.stack([m.reshape(-1) for m in mesh], axis=1)


def behaviour_actor(cfg: dict[str, Any]) -> LinearActor:
    """The deterministic behaviour gain u = K s (smoothly bounded where torque is)."""
    ds, da = system_dims(cfg)
    gain = torch.as_tensor(cfg['behavior']['gain'], dtype=torch.float64).reshape(da, ds)
    _, high = action_limits(cfg)
    limit = torch.as_tensor(high) if np.all(np.isfinite(high)) else None
    return LinearActor(ds, da, 'full', gain, limit)


def true_values(cfg: dict[str, Any], actor: nn.Module, states: np.ndarray) -> np.ndarray:
    """V(s) of the actor: −xᵀPx for a linear LQR gain, discounted deterministic rollouts otherwise."""
    gamma = cfg['gamma']
    policy = numpy_policy(actor)
    if cfg['system']['name'] == 'lqr':
        params = LQRParams.from_config(cfg)
        gain = linear_gain_of(policy, params.state_dim)
        if gain is not None:
            p = policy_value_matrix(params, gain, gamma)
            return -np.einsum('ni,ij,nj->n', states, p, states)
        return lqr_rollout_values(params, policy, states, gamma)
    steps = cfg['evaluate']['value_horizon']
    rewards = rollout(PendulumParams.from_config(cfg), policy, states, steps)['rewards']
    return rewards @ (gamma ** np.arange(steps))


def value_prediction(cfg: dict[str, Any], data: Transitions, seed: int, actor: nn.Module | None = None,
                     policy: str = 'behaviour gain') -> dict[str, Any]:
    """V̂ and V of ``actor`` (default the behaviour gain) on the grid, and the relative RMSE ‖V̂ − V‖ / ‖V‖."""
    models, _ = fit_ensemble(cfg, data, seed)
    states = state_grid(cfg, cfg['evaluate']['value_grid'])
    support = np.concatenate([data.states, data.next_states])
    support = support[np.random.default_rng(seed).choice(len(support), min(len(support), cfg['transition']['support']),
                                                          replace=False)]
    actor = behaviour_actor(cfg) if actor is None else actor
    with torch.no_grad():
        v_hat = np.mean([objective_for(cfg, m, states, support, seed + i).values(actor, torch.as_tensor(states)).numpy()
                         for i, m in enumerate(models)], axis=0)
    v_true = true_values(cfg, actor, states)
    err = float(np.sqrt(np.mean((v_hat - v_true) ** 2)) / np.sqrt(np.mean(v_true ** 2)))
    return {'relative_rmse': err, 'states': states.tolist(), 'v_hat': v_hat.tolist(), 'v_true': v_true.tolist(),
            'policy': policy, 'components': models[0].k, 'mixtures': len(models),
            'integral': cfg['transition']['integral']}
