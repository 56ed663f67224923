"""
NOPG's kernel estimator.

Exact surrogate gradient (dense and top-k sparse), bandwidths, P rows.
"""

from __future__ import annotations

import dataclasses

import numpy as np
from poem_ros.core.nopg import cv_bandwidths, fit_kernel_model, KernelObjective
from poem_ros.core.poem import SemiGradientObjective
from poem_ros.core.settings import NopgSettings
from poem_ros.envs.generators import generate
from poem_ros.envs.systems import make_system
from poem_ros.learn.objective import make_actor, state_map_of
from poem_ros.settings import load_setup
import pytest
from tiny_lqr import LQR
import torch


def _problem(sparse_k: int = 0, chunk: int = 7, gamma: float = 0.9):
    cfg = load_setup(
        None, overrides={**LQR, 'gamma': gamma, 'policy': {'kind': 'mlp', 'hidden': [6]}}
    )
    data = generate(cfg, episodes=6, steps=8, seed=0)
    sm = state_map_of(cfg)
    model = fit_kernel_model(
        data,
        sm,
        NopgSettings(action_bandwidth_factor=1.0, sparse_k=sparse_k, chunk=chunk, cv_bandwidths=8),
    )
    s0 = torch.as_tensor(np.random.default_rng(1).uniform(-1, 1, (5, 2)))
    actor = make_actor(make_system(cfg), cfg.policy, cfg.behavior.gain, sm, data, 0)[0]
    return KernelObjective(model, s0, gamma), actor, data


def _grad(actor) -> torch.Tensor:
    return torch.cat([p.grad.reshape(-1) for p in actor.parameters()])


def _autograd_j(obj: KernelObjective, actor, sparse_k: int = 0) -> torch.Tensor:
    """
    Ĵ with the solve inside the graph.

    dense, or top-k with indices fixed at the current policy.
    """
    m = obj.model
    p = torch.cat([m.p_rows(actor, rows) for rows in m.chunks()])
    if sparse_k:
        with torch.no_grad():
            idx = torch.topk(p, sparse_k, dim=1).indices
        vals = torch.gather(p, 1, idx)
        vals = vals * p.sum(1, keepdim=True) / vals.sum(1, keepdim=True)
        p = torch.zeros_like(p).scatter(1, idx, vals)
    v = torch.linalg.solve(torch.eye(m.n, dtype=p.dtype) - obj.gamma * p, m.reward)
    return m.policy_features(obj.initial_states, actor).mean(0) @ v


@pytest.mark.parametrize('sparse_k', [0, 12])
def test_surrogate_gradient_equals_autograd_through_solve(sparse_k: int) -> None:
    obj, actor, _ = _problem(sparse_k)
    actor.zero_grad()
    j = obj.backward(actor)
    g_sur = _grad(actor).clone()
    actor.zero_grad()
    j_auto = _autograd_j(obj, actor, sparse_k)
    j_auto.backward()
    g_auto = _grad(actor)
    assert j == pytest.approx(float(j_auto.detach()), rel=1e-9)
    assert torch.allclose(g_sur, g_auto, rtol=1e-6, atol=1e-9 * float(g_auto.abs().max()))


def test_rows_of_p_are_the_features_of_the_next_states_and_sum_to_one() -> None:
    obj, actor, data = _problem()
    p = obj.model.p_matrix(actor)
    nxt = torch.as_tensor(data.next_states)
    with torch.no_grad():
        direct = obj.model.features(nxt, actor(nxt))
    assert torch.allclose(p, direct, atol=1e-12)
    assert torch.allclose(p.sum(1), torch.ones(len(data), dtype=p.dtype))


def test_value_solves_the_kernel_bellman_equation() -> None:
    obj, actor, _ = _problem()
    v = obj.value_vector(actor)
    p = obj.model.p_matrix(actor)
    assert torch.allclose(v, obj.model.reward + obj.gamma * p @ v, atol=1e-10)


def test_terminal_rows_are_zero() -> None:
    _, actor, data = _problem()
    term = data.terminated.copy()
    term[::5] = True
    data = dataclasses.replace(data, terminated=term)
    cfg = load_setup(None, overrides=LQR)
    model = fit_kernel_model(data, state_map_of(cfg), NopgSettings(cv_bandwidths=8))
    p = model.p_matrix(actor)
    assert float(p[::5].abs().max()) == 0.0
    assert torch.allclose(p[1::5].sum(1), torch.ones_like(p[1::5, 0]))


def test_cv_bandwidths_scale_with_the_data_and_the_factor() -> None:
    rng = np.random.default_rng(0)
    x = rng.normal(size=(400, 2)) * np.array([1.0, 10.0])
    settings = NopgSettings(cv_bandwidths=20)
    bw = cv_bandwidths(x, 1.0, settings)
    assert 0 < bw[0] < 1.5 and 5 * bw[0] < bw[1] < 20 * bw[0]
    assert np.allclose(cv_bandwidths(x, 3.0, settings), 3.0 * bw)
    assert cv_bandwidths(np.ones((50, 1)), 2.0, settings).tolist() == [2.0]


def test_semi_gradient_is_the_full_gradient_when_nothing_follows_the_first_step() -> None:
    """
    With γ = 0 and the logged states as µ0.

    J = mean ε(s, π(s))ᵀr, so both gradients coincide.
    """
    obj, actor, data = _problem(gamma=0.0)
    states = torch.as_tensor(data.states)
    obj = KernelObjective(obj.model, states, 0.0)
    actor.zero_grad()
    obj.backward(actor)
    g_full = _grad(actor).clone()
    actor.zero_grad()
    SemiGradientObjective(obj, states).backward(actor)
    assert torch.allclose(_grad(actor), g_full, rtol=1e-9, atol=1e-12)


def test_semi_gradient_drops_the_value_term_when_gamma_is_positive() -> None:
    obj, actor, _ = _problem(gamma=0.9)
    actor.zero_grad()
    obj.backward(actor)
    g_full = _grad(actor).clone()
    actor.zero_grad()
    semi = SemiGradientObjective(obj, obj.initial_states)
    assert semi.backward(actor) == pytest.approx(obj.evaluate(actor), rel=1e-12)
    assert not torch.allclose(_grad(actor), g_full, rtol=1e-3)
