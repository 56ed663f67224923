"""
A linear system with a quadratic reward where one linear expert is the exact model.

x′ = Ax + Bu from random states and actions, r = −(x′ᵀQx′ + uᵀRu): the rollout method's model,
reward and LQR are exact here (test/core/test_rollout.py, test_critic.py).
"""

from __future__ import annotations

import numpy as np
from poem_ros.core.dataset import Transitions
from poem_ros.core.local_dynamics import fit_local_dynamics
from poem_ros.core.mixture import EMSettings
from poem_ros.core.representation import StateMap
from poem_ros.core.rollout import fit_quadratic_reward, model_inputs, RolloutObjective
import pytest
import torch
from torch import nn

A = np.array([[1.0, 0.1], [0.0, 0.95]])
B = np.array([[0.005], [0.1]])
Q = np.diag([1.0, 0.1])
R = np.array([[0.01]])
GAMMA = 0.95


def linear_data(n: int = 3000, seed: int = 0) -> Transitions:
    """Random states and actions of x′ = Ax + Bu, r = −(x′ᵀQx′ + uᵀRu)."""
    rng = np.random.default_rng(seed)
    x = rng.uniform(-1, 1, (n, 2))
    u = rng.uniform(-1, 1, (n, 1))
    nxt = x @ A.T + u @ B.T
    r = -np.einsum('ni,ij,nj->n', nxt, Q, nxt) - np.einsum('ni,ij,nj->n', u, R, u)
    return Transitions(x, u, r, nxt, np.zeros(n, bool), np.zeros(n, bool), np.arange(n) // 10)


def linear_objective(data: Transitions, horizon: int = 30) -> RolloutObjective:
    """One linear expert (exact here), the quadratic reward, 16 starts."""
    sm = StateMap(2, ())
    em = EMSettings(None, 1e-9, 1e-6, 50, 1, 0)
    dyn = fit_local_dynamics(data, sm, 1, np.array([-1.0]), np.array([1.0]), em)
    reward, _ = fit_quadratic_reward(dyn, data, 1e-10)
    s0 = torch.as_tensor(np.random.default_rng(1).uniform(-0.5, 0.5, (16, 2)))
    with torch.no_grad():
        logp = dyn.gmr.log_marginal(
            model_inputs(dyn, torch.as_tensor(data.states), torch.as_tensor(data.actions))
        )
    floor = float(np.quantile(logp.numpy(), 0.01))
    return RolloutObjective(dyn, reward, s0, GAMMA, horizon, floor, 1.0,
                            float(np.ptp(data.rewards)))


def assert_finite_difference(obj: RolloutObjective, actor: nn.Module, grad: torch.Tensor) -> None:
    """Assert ``grad`` of Ĵ by the actor's two gains is the central difference of Ĵ."""
    eps = 1e-6
    for i in range(2):
        with torch.no_grad():
            actor.gain[0, i] += eps
        up = obj.evaluate(actor)
        with torch.no_grad():
            actor.gain[0, i] -= 2 * eps
        down = obj.evaluate(actor)
        with torch.no_grad():
            actor.gain[0, i] += eps
        assert (up - down) / (2 * eps) == pytest.approx(float(grad[0, i]), rel=1e-5, abs=1e-8)
