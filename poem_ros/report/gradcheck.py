"""Gradient direction against the truth (`poem gradcheck`, thesis Figures 5.8, 5.9).

LQR: diagonal gains drawn from N(gradcheck.gain_mean, gradcheck.gain_std), truth in closed form.
Pendulum: a two-parameter linear actor, truth by central finite differences of exact
deterministic rollouts from the configured initial states. The best constant direction (the
normalised mean of the true gradients, an oracle) is printed beside POEM as the bar to beat.
The gradient is that of the objective `poem fit` ascends: the guard.ensemble mixtures combined by
guard.pessimism (the density penalty left out: it is not part of Ĵ).
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch

from poem_ros.config import system_dims
from poem_ros.core.dataset import Transitions
from poem_ros.core.poem import EnsembleObjective
from poem_ros.core.policies import LinearActor
from poem_ros.envs.lqr import LQRParams, UnstableGainError, expected_return_gradient
from poem_ros.envs.pendulum import PendulumParams, rollout
from poem_ros.pipeline import action_limits, fit_ensemble, initial_states, objective_for
from poem_ros.report.evaluation import lqr_initial_states

__all__ = ['angle_deg', 'gradcheck']


def angle_deg(a: np.ndarray, b: np.ndarray) -> float:
    """Angle between two vectors in degrees."""
    cos = float(a @ b / (np.linalg.norm(a) * np.linalg.norm(b) + 1e-300))
    return float(np.degrees(np.arccos(np.clip(cos, -1.0, 1.0))))


def _draw_gains(cfg: dict[str, Any], count: int, rng: np.random.Generator) -> np.ndarray:
    """Parameter vectors of the test policies."""
    g = cfg['gradcheck']
    return rng.normal(np.asarray(g['gain_mean']), np.asarray(g['gain_std']), size=(count, len(g['gain_mean'])))


def _pendulum_truth(cfg: dict[str, Any], params: np.ndarray, s0: np.ndarray) -> np.ndarray:
    """∇J by central differences of discounted deterministic rollouts of u = 2·tanh(Ks/2)."""
    pp = PendulumParams.from_config(cfg)
    eps = cfg['gradcheck']['fd_eps']
    steps = cfg['gradcheck']['rollout_steps']
    disc = cfg['gamma'] ** np.arange(steps)
    limit = pp.max_torque

    def j(theta: np.ndarray) -> float:
        def policy(s: np.ndarray) -> np.ndarray:
            return limit * np.tanh((s @ theta.reshape(1, -1).T) / limit)
        return float((rollout(pp, policy, s0, steps)['rewards'] @ disc).mean())

    basis = np.eye(params.size)
    return np.array([(j(params + eps * e) - j(params - eps * e)) / (2 * eps) for e in basis])


def gradcheck(cfg: dict[str, Any], data: Transitions, policies: int, seed: int) -> dict[str, Any]:
    """POEM's gradient and the true one for each drawn policy, their angles and summary figures."""
    ds, da = system_dims(cfg)
    _, high = action_limits(cfg)
    models, _ = fit_ensemble(cfg, data, seed)
    rng = np.random.default_rng(seed)
    lqr = cfg['system']['name'] == 'lqr'
    if lqr:
        init = lqr_initial_states(cfg)
        s0 = init.sample(np.random.default_rng(seed + 1), 256) if init.kind == 'uniform' else init.points
        params = LQRParams.from_config(cfg)
    else:
        s0 = initial_states(cfg, data, seed)
    support = np.concatenate([data.states, data.next_states])
    support = support[rng.choice(len(support), min(len(support), cfg['transition']['support']), replace=False)]
    obj = EnsembleObjective([objective_for(cfg, m, s0, support, seed + i) for i, m in enumerate(models)],
                            cfg['guard']['pessimism'])
    rows: list[dict[str, Any]] = []
    draws = _draw_gains(cfg, 4 * policies, rng)
    for theta in draws:
        if len(rows) == policies:
            break
        if lqr:
            gain = np.diag(theta) if theta.size == ds == da else theta.reshape(da, ds)
            try:
                truth = expected_return_gradient(params, gain, cfg['gamma'], init)
            except UnstableGainError:
                continue
            truth = np.diag(truth) if theta.size == ds == da else truth.reshape(-1)
            actor = LinearActor(ds, da, 'diagonal' if theta.size == ds == da else 'full',
                                torch.as_tensor(gain), None)
        else:
            truth = _pendulum_truth(cfg, theta, s0)
            actor = LinearActor(ds, da, 'full', torch.as_tensor(theta.reshape(da, ds)),
                                torch.as_tensor(high))
        actor.zero_grad()
        obj.backward(actor)
        est = actor.gain.grad.detach().reshape(-1).numpy()
        rows.append({'params': theta.tolist(), 'grad_hat': est.tolist(), 'grad_true': truth.tolist(),
                     'angle_deg': angle_deg(est, truth)})
    if not rows:
        raise ValueError(f'none of {len(draws)} drawn gains is stable; change gradcheck.gain_mean/gain_std')
    angles = np.array([r['angle_deg'] for r in rows])
    truths = np.array([r['grad_true'] for r in rows])
    unit = truths / np.linalg.norm(truths, axis=1, keepdims=True)
    const = unit.mean(0)
    const_angles = np.array([angle_deg(const, t) for t in truths])
    return {'policies': rows, 'median_angle_deg': float(np.median(angles)),
            'fraction_below_90': float(np.mean(angles < 90.0)),
            'constant_direction': const.tolist(), 'constant_median_angle_deg': float(np.median(const_angles)),
            'components': models[0].k, 'mixtures': len(models), 'integral': cfg['transition']['integral']}
