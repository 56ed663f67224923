"""Ĵ and its gradient: the surrogate of eq. (4.11) equals autograd through the solve and FD."""

from __future__ import annotations

import numpy as np
from poem_ros.core.bellman import solve_value
from poem_ros.core.dataset import Transitions
from poem_ros.core.model import fit_model
from poem_ros.core.poem import EnsembleObjective, Objective
from poem_ros.core.transition import BlockIntegral
from poem_ros.envs.systems import make_system
from poem_ros.learn.objective import make_actor, member_objective, state_map_of
from poem_ros.settings import load_setup
import pytest
from tiny_lqr import LQR, tiny_lqr
import torch


def _problem(integral: str, covariance: str, policy: str = 'linear', k: int = 6):
    obj, fresh = tiny_lqr({'mixture': {'components': [k], 'covariance': covariance},
                           'transition': {'integral': integral, 'samples': 64, 'support': 60},
                           'policy': {'kind': policy, 'hidden': [8]}}, episodes=30, support=60)
    return obj, fresh()


def _full_autograd_j(obj: Objective, actor) -> torch.Tensor:
    p = obj.integral.p_matrix(
        actor, obj.integral.nodes() if isinstance(obj.integral, BlockIntegral) else None
    )
    lam = torch.eye(p.shape[0], dtype=p.dtype) - obj.gamma * p
    v = torch.linalg.solve(lam, obj.model.reward)
    return obj.model.policy_features(obj.initial_states, actor).mean(0) @ v


def _grad(actor) -> torch.Tensor:
    return torch.cat([p.grad.reshape(-1) for p in actor.parameters()])


def _fd_gain_gradient(evaluate, actor, eps: float = 1e-6) -> torch.Tensor:
    """Central differences of ``evaluate(actor)`` in each entry of the linear actor's gain."""
    fd = torch.zeros_like(actor.gain)
    for i in range(actor.gain.numel()):
        with torch.no_grad():
            actor.gain[i] += eps
        jp = evaluate(actor)
        with torch.no_grad():
            actor.gain[i] -= 2 * eps
        jm = evaluate(actor)
        with torch.no_grad():
            actor.gain[i] += eps
        fd[i] = (jp - jm) / (2 * eps)
    return fd


_SURROGATE_CASES = [
    ('crn', 'block', 'linear'),
    ('unscented', 'block', 'mlp'),
    ('gauss-hermite-3', 'block', 'linear'),
    ('taylor', 'full', 'linear'),
    ('taylor', 'full', 'mlp'),
]


@pytest.mark.parametrize('integral,covariance,policy,chunked',
                         [case + (False,) for case in _SURROGATE_CASES]
                         + [case + (True,) for case in _SURROGATE_CASES if case[1] == 'block'])
def test_surrogate_gradient_equals_autograd_through_solve(
    integral: str, covariance: str, policy: str, chunked: bool, monkeypatch: pytest.MonkeyPatch
) -> None:
    """
    Both block paths give autograd's gradient.

    All rows built once with their graph, or chunk by chunk.
    """
    if chunked:
        monkeypatch.setattr(
            BlockIntegral,
            'chunks',
            lambda self, raw: [slice(i, i + 2) for i in range(0, raw.shape[0], 2)],
        )
    obj, actor = _problem(integral, covariance, policy)
    actor.zero_grad()
    j = obj.backward(actor)
    g_sur = _grad(actor).clone()
    actor.zero_grad()
    j_full = _full_autograd_j(obj, actor)
    j_full.backward()
    g_full = _grad(actor)
    assert j == pytest.approx(float(j_full), rel=1e-10)
    assert torch.allclose(g_sur, g_full, rtol=1e-6, atol=1e-10 * float(g_full.abs().max()))


@pytest.mark.parametrize(
    'integral,covariance', [('crn', 'block'), ('taylor', 'full'), ('projected', 'full')]
)
def test_gradient_matches_finite_differences(integral: str, covariance: str) -> None:
    obj, actor = _problem(integral, covariance)
    actor.zero_grad()
    obj.backward(actor)
    g = actor.gain.grad.clone()
    assert torch.allclose(g, _fd_gain_gradient(obj.evaluate, actor), rtol=1e-5, atol=1e-8)


def test_value_solves_bellman() -> None:
    rng = np.random.default_rng(0)
    p = torch.as_tensor(rng.random((6, 6)) / 6)
    r = torch.as_tensor(rng.normal(size=6))
    e0 = torch.as_tensor(rng.random(6))
    v, mu = solve_value(p, r, e0, 0.9)
    assert torch.allclose(v, r + 0.9 * p @ v, atol=1e-12)
    assert torch.allclose(mu, e0 + 0.9 * p.T @ mu, atol=1e-12)


def test_pessimistic_ensemble_gradient_is_exact() -> None:
    a, actor = _problem('crn', 'block', k=5)
    b, _ = _problem('crn', 'block', k=4)
    ens = EnsembleObjective([a, b], pessimism=1.0)
    actor.zero_grad()
    ens.backward(actor)
    g = actor.gain.grad.clone()
    assert torch.allclose(
        g, _fd_gain_gradient(lambda a: ens.evaluate(a)[0], actor), rtol=1e-5, atol=1e-8
    )


def test_pessimistic_ensemble_solves_each_member_once_and_accumulates_scaled() -> None:
    a, actor = _problem('crn', 'block', k=5)
    b, _ = _problem('crn', 'block', k=4)
    calls: list[str] = []

    class Counted:
        def __init__(self, inner, name: str) -> None:
            self.inner, self.name = inner, name

        def evaluate(self, actor):
            calls.append(f'evaluate {self.name}')
            return self.inner.evaluate(actor)

        def backward(self, actor, scale: float = 1.0) -> float:
            calls.append(f'backward {self.name}')
            return self.inner.backward(actor, scale)

    ens = EnsembleObjective([Counted(a, 'a'), Counted(b, 'b')], pessimism=1.0)
    actor.zero_grad()
    j, js = ens.backward(actor)
    assert calls == ['backward a', 'backward b']
    assert j == pytest.approx(ens.evaluate(actor)[0], rel=1e-12) and js == [
        a.evaluate(actor),
        b.evaluate(actor),
    ]
    g = actor.gain.grad.clone()
    actor.gain.grad = torch.ones_like(g)
    ens.backward(actor, scale=0.5)
    torch.testing.assert_close(actor.gain.grad, 1.0 + 0.5 * g, rtol=1e-10, atol=1e-12)


def test_terminal_transitions_end_the_value() -> None:
    cfg = load_setup(
        None,
        overrides={**LQR, 'mixture': {'components': [4]}, 'transition': {'integral': 'unscented'}},
    )
    rng = np.random.default_rng(0)
    s = rng.uniform(-1, 1, (400, 2))
    a = rng.normal(size=(400, 2))
    r = -(s ** 2).sum(1) - (a ** 2).sum(1)
    data = Transitions(s, a, r, s * 1.1, np.ones(400, bool), np.zeros(400, bool), np.arange(400))
    sm = state_map_of(cfg)
    system = make_system(cfg)
    model, _ = fit_model(
        data, sm, cfg.gamma, cfg.mixture, system.action_low, system.action_high, 0, cfg.qvalue
    )
    assert model.layout.cont is not None
    obj = member_objective(cfg.transition, cfg.gamma, model, s[:10], s[:10], 0)
    actor, _, _ = make_actor(system, cfg.policy, cfg.behavior.gain, sm, data, 0)
    with torch.no_grad():
        reward_model = (model.policy_features(obj.initial_states, actor) @ model.reward).mean()
    assert obj.evaluate(actor) == pytest.approx(float(reward_model), rel=1e-9)


def test_density_penalty_gradient_is_exact_and_lowers_the_objective() -> None:
    from poem_ros.core.guards import density_floor, DensityPenalty
    obj, actor = _problem('crn', 'block', k=5)
    states = obj.initial_states
    data_floor = density_floor(
        obj.model,
        Transitions(
            states.numpy(),
            actor(states).detach().numpy(),
            np.zeros(len(states)),
            states.numpy(),
            np.zeros(len(states), bool),
            np.zeros(len(states), bool),
            np.arange(len(states)),
        ),
        0.9,
    )
    pen = DensityPenalty(obj.model, states, data_floor, 5.0)
    ens = EnsembleObjective([obj], penalty=pen)
    plain = EnsembleObjective([obj])
    assert ens.evaluate(actor)[0] < plain.evaluate(actor)[0]
    actor.zero_grad()
    ens.backward(actor)
    g = actor.gain.grad.clone()
    assert torch.allclose(
        g, _fd_gain_gradient(lambda a: ens.evaluate(a)[0], actor), rtol=1e-5, atol=1e-8
    )
