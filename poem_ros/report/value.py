"""Value prediction against the truth (`poem value`, thesis Figures 5.3, 5.5, 5.7).

The configured behaviour gain is evaluated by POEM on the given data and by the truth on a grid
over the initial-state box: LQR in closed form, the pendulum by deterministic rollouts. V̂ is the
mean over the guard.ensemble mixtures, the models `poem fit` learns from.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch

from poem_ros.config import system_dims
from poem_ros.core.dataset import Transitions
from poem_ros.core.policies import LinearActor
from poem_ros.envs.lqr import LQRParams, policy_value_matrix
from poem_ros.envs.pendulum import PendulumParams, rollout
from poem_ros.pipeline import action_limits, fit_ensemble, objective_for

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


def true_values(cfg: dict[str, Any], actor: LinearActor, states: np.ndarray) -> np.ndarray:
    """V(s) of the actor: −xᵀPx for the LQR, discounted rollouts for the pendulum."""
    gamma = cfg['gamma']
    if cfg['system']['name'] == 'lqr':
        params = LQRParams.from_config(cfg)
        p = policy_value_matrix(params, actor.matrix().detach().numpy(), gamma)
        return -np.einsum('ni,ij,nj->n', states, p, states)
    params = PendulumParams.from_config(cfg)

    def policy(s: np.ndarray) -> np.ndarray:
        with torch.no_grad():
            return actor(torch.as_tensor(s)).numpy()

    steps = cfg['evaluate']['value_horizon']
    rewards = rollout(params, policy, states, steps)['rewards']
    return rewards @ (gamma ** np.arange(steps))


def value_prediction(cfg: dict[str, Any], data: Transitions, seed: int) -> dict[str, Any]:
    """V̂ and V on the grid, and the relative RMSE ‖V̂ − V‖ / ‖V‖."""
    models, _ = fit_ensemble(cfg, data, seed)
    states = state_grid(cfg, cfg['evaluate']['value_grid'])
    support = np.concatenate([data.states, data.next_states])
    support = support[np.random.default_rng(seed).choice(len(support), min(len(support), cfg['transition']['support']),
                                                          replace=False)]
    actor = behaviour_actor(cfg)
    v_hat = np.mean([objective_for(cfg, m, states, support, seed + i).values(actor, torch.as_tensor(states)).numpy()
                     for i, m in enumerate(models)], axis=0)
    v_true = true_values(cfg, actor, states)
    err = float(np.sqrt(np.mean((v_hat - v_true) ** 2)) / np.sqrt(np.mean(v_true ** 2)))
    return {'relative_rmse': err, 'states': states.tolist(), 'v_hat': v_hat.tolist(), 'v_true': v_true.tolist(),
            'components': models[0].k, 'mixtures': len(models), 'integral': cfg['transition']['integral']}
