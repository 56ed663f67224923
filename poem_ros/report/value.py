"""
Value prediction against the truth (`poem value`, thesis Figures 5.3, 5.5, 5.7).

The configured behaviour gain, or the actor of a finished run, is valued by the objective `poem
fit` ascends (:func:`~poem_ros.learn.estimators.build_objective`: V̂ is the mean over its members,
the guard.ensemble mixtures fitted on the training split) and by the system's truth on a grid over
the initial-state box: the LQR in closed form (rollouts for a nonlinear actor), the pendulum by
deterministic rollouts.
"""

from __future__ import annotations

from typing import Any, TYPE_CHECKING

import numpy as np
from poem_ros.core.dataset import Transitions
from poem_ros.core.policies import LinearActor
from poem_ros.envs.systems import box_grid, make_system
from poem_ros.learn.estimators import build_objective
from poem_ros.learn.objective import model_size_of
from poem_ros.report.evaluation import numpy_policy
import torch
from torch import nn

if TYPE_CHECKING:
    from poem_ros.envs.base import System
    from poem_ros.envs.settings import ReadsGeneration, ReadsSystemSections
    from poem_ros.learn.sections import ReadsProblemSections

__all__ = ['state_grid', 'behaviour_actor', 'true_values', 'value_prediction']


def state_grid(system: System, points: int) -> np.ndarray:
    """
    Return a points × points grid over the system's initial-state box.

    data's start box unless µ0 is uniform.
    """
    init, data = system.sections.initial_state, system.sections.data
    low, high = np.asarray(init.low), np.asarray(init.high)
    if init.kind != 'uniform':
        low, high = np.asarray(data.initial_low), np.asarray(data.initial_high)
    return box_grid(low, high, points)


def behaviour_actor(setup: ReadsGeneration) -> LinearActor:
    """Return the deterministic behaviour gain u = K s (smoothly bounded where torque is)."""
    system = make_system(setup)
    ds, da = system.state_dim, system.action_dim
    gain = torch.as_tensor(setup.behavior.gain, dtype=torch.float64).reshape(da, ds)
    limit = torch.as_tensor(system.action_high) if system.bounded else None
    return LinearActor(ds, da, 'full', gain, limit)


def true_values(setup: ReadsSystemSections, actor: nn.Module, states: np.ndarray) -> np.ndarray:
    """V(s) of the actor by the system's truth."""
    return make_system(setup).true_values(numpy_policy(actor), states)


def value_prediction(setup: ReadsProblemSections, data: Transitions, seed: int,
                     actor: nn.Module | None = None,
                     policy: str = 'behaviour gain') -> dict[str, Any]:
    """
    V̂ and V of ``actor`` (default the behaviour gain) on the grid.

    And the relative RMSE ‖V̂ − V‖ / ‖V‖.
    """
    problem = build_objective(setup, data, seed)
    states = state_grid(make_system(setup), setup.evaluate.value_grid)
    actor = behaviour_actor(setup) if actor is None else actor
    with torch.no_grad():
        v_hat = np.mean(
            [m.values(actor, torch.as_tensor(states)).numpy() for m in problem.objective.members],
            axis=0,
        )
    v_true = true_values(setup, actor, states)
    err = float(np.sqrt(np.mean((v_hat - v_true) ** 2)) / np.sqrt(np.mean(v_true ** 2)))
    return {
        'relative_rmse': err,
        'states': states.tolist(),
        'v_hat': v_hat.tolist(),
        'v_true': v_true.tolist(),
        'policy': policy,
        **model_size_of(problem),
        'mixtures': problem.model_summary['ensemble'],
        'integral': problem.model_summary['integral'],
        'objective': problem.data_used,
        'v_hat_is': problem.model_summary.get('j_hat_is', 'a value estimate'),
    }
