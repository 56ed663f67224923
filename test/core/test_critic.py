"""
The value beyond the horizon: λ-returns, a critic that learns the policy's tail, its gradient.

On the linear system of test_rollout (one linear expert is the exact model, r̂ exact): a short
rollout ending in V learned by TD(λ) scores what a long rollout scores, the gradient of Ĵ runs
through V(s_T), and an optimisation interrupted and resumed ends where an uninterrupted one does.
"""

from __future__ import annotations

import copy
from pathlib import Path

from linear_rollout import assert_finite_difference, GAMMA, linear_data, linear_objective
from poem_ros.core.critic import CriticSettings, lambda_returns, TdCritic, ValueCritic
from poem_ros.core.optimise import optimise, OptimiserSettings
from poem_ros.core.poem import EnsembleObjective
from poem_ros.core.policies import LinearActor
from poem_ros.core.rollout import RolloutObjective
import pytest
import torch

GAIN = torch.tensor([[-3.0, -1.5]], dtype=torch.float64)


def test_lambda_returns_are_td_at_0_and_the_bootstrapped_return_at_1() -> None:
    gen = torch.Generator().manual_seed(0)
    rewards = torch.randn(4, 3, generator=gen, dtype=torch.float64)
    values = torch.randn(5, 3, generator=gen, dtype=torch.float64)
    np_td = rewards + 0.9 * values[1:]
    torch.testing.assert_close(lambda_returns(rewards, values, 0.9, 0.0), np_td)
    whole = torch.stack([
        sum(0.9 ** (k - t) * rewards[k] for k in range(t, 4)) + 0.9 ** (4 - t) * values[4]
        for t in range(4)
    ])
    torch.testing.assert_close(lambda_returns(rewards, values, 0.9, 1.0), whole)


def _with_critic(horizon: int, warmup: int, seed: int = 0,
                 ceiling: float = float('inf')) -> RolloutObjective:
    """Return the linear objective over ``horizon`` steps, ending in an untrained V."""
    obj = linear_objective(linear_data(), horizon)
    dim = obj.dynamics.z(obj.initial_states[:1]).shape[1]
    settings = CriticSettings(hidden=(32, 32), lr=3e-3, steps=3, lam=0.9, warmup=warmup,
                              seed=seed, ceiling=ceiling)
    obj.critic = TdCritic(ValueCritic(obj.dynamics.z, dim, settings.hidden, 1.0, seed), GAMMA,
                          settings)
    return obj


def _actor() -> LinearActor:
    """Return a stabilising linear feedback of the test system."""
    return LinearActor(2, 1, 'full', GAIN.clone(), None)


def test_an_untrained_critic_adds_nothing() -> None:
    obj = _with_critic(5, 0)
    plain = linear_objective(linear_data(), 5)
    assert obj.evaluate(_actor()) == plain.evaluate(_actor())


def test_a_short_rollout_with_the_learned_tail_scores_what_a_long_one_does() -> None:
    long = linear_objective(linear_data(), 200).evaluate(_actor())
    short = linear_objective(linear_data(), 5).evaluate(_actor())
    obj = _with_critic(5, 10000)
    obj.warm_up(_actor())
    with_tail = obj.evaluate(_actor())
    assert abs(short - long) > 0.4 * abs(long)
    assert with_tail == pytest.approx(long, rel=0.02)


def test_no_target_is_above_the_ceiling() -> None:
    obj = _with_critic(5, 2000, ceiling=-1.0)
    obj.warm_up(_actor())
    with torch.no_grad():
        states = torch.stack(obj._returns(_actor())[2])
        values = obj.critic(states.reshape(-1, 2))
    free = _with_critic(5, 2000)
    free.warm_up(_actor())
    with torch.no_grad():
        unbounded = free.critic(states.reshape(-1, 2))
    assert float(unbounded.max()) > -0.8
    assert float(values.max()) < -0.85  # held near the ceiling, not at -0.64


def test_the_gradient_runs_through_the_value_at_the_horizon() -> None:
    obj = _with_critic(5, 300)
    actor = _actor()
    obj.warm_up(actor)
    frozen = copy.deepcopy(obj.critic.state_dict())
    actor.zero_grad()
    j = obj.backward(actor)
    grad = actor.gain.grad.clone()
    updated = copy.deepcopy(obj.critic.state_dict())
    obj.critic.load_state_dict(frozen)
    assert j == pytest.approx(obj.evaluate(actor), rel=1e-12)
    assert_finite_difference(obj, actor, grad)
    plain = linear_objective(linear_data(), 5)
    actor.zero_grad()
    plain.backward(actor)
    assert not torch.allclose(actor.gain.grad, grad)
    # the backward step trained V on its own rollout afterwards
    changed = [not torch.equal(updated['critic'][k], frozen['critic'][k])
               for k in frozen['critic']]
    assert any(changed)


def test_a_resumed_fit_with_a_critic_ends_where_an_uninterrupted_one_does(
        tmp_path: Path) -> None:
    def run(iterations: int, checkpoint: Path | None) -> tuple[LinearActor, list[dict]]:
        obj = _with_critic(5, 50)
        actor = _actor()
        obj.warm_up(actor)
        result = optimise(actor, EnsembleObjective([obj]),
                          OptimiserSettings(lr=0.01, iterations=iterations, checkpoint_every=5),
                          checkpoint=checkpoint)
        return actor, result.history

    ckpt = tmp_path / 'checkpoint.pt'
    run(10, ckpt)
    resumed, history = run(20, ckpt)
    straight, straight_history = run(20, None)
    resumed_js = [row['j_hat'] for row in history[10:]]
    assert resumed_js == [row['j_hat'] for row in straight_history[10:]]
    assert torch.equal(resumed.gain, straight.gain)
