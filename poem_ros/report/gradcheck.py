"""
Gradient direction against the truth (`poem gradcheck`, thesis Figures 5.8, 5.9).

The gradient judged is that of the objective `poem fit` ascends
(:func:`~poem_ros.learn.estimators.build_objective`: the same training split, guard.ensemble
mixtures combined by guard.pessimism, density penalty, support states and µ0) at linear policies
drawn from N(gradcheck.gain_mean, gradcheck.gain_std): the LQR's diagonal gains with their
closed-form gradient, the pendulum's two-parameter bounded actor with central finite differences of
exact rollouts. The best constant direction (the normalised mean of the true gradients, an oracle)
is printed beside POEM as the bar to beat.
"""

from __future__ import annotations

from typing import Any, TYPE_CHECKING

import numpy as np
from poem_ros.core.dataset import Transitions
from poem_ros.core.policies import LinearActor
from poem_ros.errors import UsageError
from poem_ros.learn.estimators import build_objective
from poem_ros.learn.objective import model_size_of
from poem_ros.learn.seeds import Seeds
import torch

if TYPE_CHECKING:
    from poem_ros.envs.settings import GradcheckSettings
    from poem_ros.learn.sections import ReadsProblemSections

__all__ = ['angle_deg', 'gradcheck']


def angle_deg(a: np.ndarray, b: np.ndarray) -> float:
    """Angle between two vectors in degrees."""
    cos = float(a @ b / (np.linalg.norm(a) * np.linalg.norm(b) + 1e-300))
    return float(np.degrees(np.arccos(np.clip(cos, -1.0, 1.0))))


def _draw_gains(g: GradcheckSettings, count: int, rng: np.random.Generator) -> np.ndarray:
    """Parameter vectors of the test policies: N(gain_mean, gain_std²) of the gradcheck section."""
    return rng.normal(
        np.asarray(g.gain_mean), np.asarray(g.gain_std), size=(count, len(g.gain_mean))
    )


def gradcheck(setup: ReadsProblemSections, data: Transitions, policies: int,
              seed: int) -> dict[str, Any]:
    """
    Compare POEM's gradient with the true one for each drawn policy.

    Their angles, Ĵ, and summary figures.
    """
    problem = build_objective(setup, data, seed)
    system, obj = problem.system, problem.objective
    ds, da = system.state_dim, system.action_dim
    s0 = problem.initial_states
    structure, bounded = system.gradcheck_structure()
    limit = torch.as_tensor(system.action_high) if bounded else None
    rows: list[dict[str, Any]] = []
    draws = _draw_gains(setup.gradcheck, 4 * policies,
                        np.random.default_rng(Seeds(seed).policies()))
    for theta in draws:
        if len(rows) == policies:
            break
        truth = system.true_gradient(theta, s0)
        if truth is None:
            continue
        gain = torch.as_tensor(
            np.diag(theta) if structure == 'diagonal' else theta.reshape(da, ds)
        )
        actor = LinearActor(ds, da, structure, gain, limit)
        actor.zero_grad()
        j_hat, _ = obj.backward(actor)
        est = actor.gain.grad.detach().reshape(-1).numpy()
        rows.append({
            'params': theta.tolist(),
            'grad_hat': est.tolist(),
            'grad_true': truth.tolist(),
            'angle_deg': angle_deg(est, truth),
            'j_hat': j_hat,
        })
    if not rows:
        raise UsageError(
            f'none of {len(draws)} drawn gains is stable; change gradcheck.gain_mean/gain_std'
        )
    angles = np.array([r['angle_deg'] for r in rows])
    truths = np.array([r['grad_true'] for r in rows])
    unit = truths / np.linalg.norm(truths, axis=1, keepdims=True)
    const = unit.mean(0)
    const_angles = np.array([angle_deg(const, t) for t in truths])
    return {
        'policies': rows,
        'median_angle_deg': float(np.median(angles)),
        'fraction_below_90': float(np.mean(angles < 90.0)),
        'constant_direction': const.tolist(),
        'constant_median_angle_deg': float(np.median(const_angles)),
        **model_size_of(problem),
        'mixtures': problem.model_summary['ensemble'],
        'integral': problem.model_summary['integral'],
        'objective': problem.data_used,
    }
