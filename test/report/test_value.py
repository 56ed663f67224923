"""
`poem value` and `poem gradcheck` judge the objective `poem fit` ascends.

Its split, mixtures, penalty and µ0.
"""

from __future__ import annotations

import numpy as np
from poem_ros.core.policies import LinearActor
from poem_ros.envs.generators import generate
from poem_ros.envs.systems import make_system
from poem_ros.learn.estimators import build_objective
from poem_ros.learn.objective import fit_ensemble, member_objective, split_episodes
from poem_ros.report.gradcheck import gradcheck
from poem_ros.report.value import behaviour_actor, state_grid, true_values, value_prediction
from poem_ros.settings import load_setup, Setup
import pytest
from tiny_lqr import LQR
import torch
from torch import nn


def _config(ensemble: int, **guard: float) -> Setup:
    return load_setup(
        None,
        overrides={
            **LQR,
            'mixture': {'components': [6]},
            'guard': {'ensemble': ensemble, **guard},
            'transition': {'integral': 'unscented'},
            'evaluate': {'value_grid': 4},
        },
    )


def test_value_of_an_ensemble_is_the_mean_of_its_mixtures() -> None:
    torch.set_num_threads(1)
    cfg = _config(2)
    data = generate(cfg, episodes=60, steps=6, seed=0)
    both = value_prediction(cfg, data, 0)
    assert both['mixtures'] == 2
    states = np.asarray(both['states'])
    train, held = split_episodes(data, cfg.guard.holdout_fraction, 0)
    assert held is not None and both['objective']['train_transitions'] == len(
        train
    )  # fit's split, not all data
    models, _ = fit_ensemble(make_system(cfg), cfg, train, 0)
    each = [
        member_objective(cfg.transition, cfg.gamma, m, states, data.states, i)
        .values(behaviour_actor(cfg), torch.as_tensor(states))
        .numpy()
        for i, m in enumerate(models)
    ]
    assert not np.allclose(each[0], each[1])  # two different mixtures
    np.testing.assert_allclose(both['v_hat'], np.mean(each, axis=0), rtol=1e-10)
    np.testing.assert_allclose(value_prediction(_config(1), data, 0)['v_hat'], each[0], rtol=1e-10)


def test_gradcheck_reports_how_many_mixtures_it_averaged() -> None:
    torch.set_num_threads(1)
    cfg = _config(2)
    data = generate(cfg, episodes=60, steps=6, seed=0)
    two, one = gradcheck(cfg, data, 3, 0), gradcheck(_config(1), data, 3, 0)
    assert (two['mixtures'], one['mixtures']) == (2, 1)
    assert (
        [p['params'] for p in two['policies']]
        == [p['params'] for p in one['policies']]
    )  # same draws
    assert two['policies'][0]['grad_hat'] != one['policies'][0]['grad_hat']
    assert all(np.isfinite(p['angle_deg']) for p in two['policies'])


class _Bent(nn.Module):
    """The behaviour gain plus a nonlinearity too small to change its value beyond 1e-6."""

    def __init__(self, linear: nn.Module) -> None:
        super().__init__()
        self.linear = linear

    def forward(self, s: torch.Tensor) -> torch.Tensor:
        return self.linear(s) + 1e-7 * torch.tanh(s)


def test_a_nonlinear_lqr_actor_is_valued_by_discounted_rollouts() -> None:
    cfg = _config(1)
    states = state_grid(make_system(cfg), 4)
    closed = true_values(cfg, behaviour_actor(cfg), states)
    rolled = true_values(cfg, _Bent(behaviour_actor(cfg)), states)
    assert not np.array_equal(closed, rolled)  # the rollout branch, not the closed form
    np.testing.assert_allclose(rolled, closed, rtol=1e-5)


def test_value_of_a_given_actor_replaces_the_behaviour_gain() -> None:
    torch.set_num_threads(1)
    cfg = _config(1)
    data = generate(cfg, episodes=60, steps=6, seed=0)
    gain = torch.tensor([[-0.5, 0.0], [0.0, -0.4]], dtype=torch.float64)
    actor = LinearActor(2, 2, 'full', gain, None)
    out = value_prediction(cfg, data, 0, actor, 'a test gain')
    assert out['policy'] == 'a test gain'
    states = np.asarray(out['states'])
    model = build_objective(cfg, data, 0).models[0]
    with torch.no_grad():
        v_hat = (
            member_objective(cfg.transition, cfg.gamma, model, states, data.states, 0)
            .values(actor, torch.as_tensor(states))
            .numpy()
        )
    np.testing.assert_allclose(out['v_hat'], v_hat, rtol=1e-10)
    np.testing.assert_allclose(out['v_true'], true_values(cfg, actor, states), rtol=1e-12)
    assert not np.allclose(out['v_true'], value_prediction(cfg, data, 0)['v_true'])


def test_gradcheck_judges_the_j_hat_and_gradient_fit_ascends() -> None:
    """
    Ĵ and ∇Ĵ of gradcheck's policies are those of poem fit's objective.

    Same split, penalty, µ0, seed.
    """
    torch.set_num_threads(1)
    cfg = _config(2, pessimism=1.0, density_weight=0.5)
    data = generate(cfg, episodes=60, steps=6, seed=0)
    out = gradcheck(cfg, data, 3, 5)
    assert (
        out['objective']['density_weight'] == 0.5 and out['objective']['held_out_transitions'] > 0
    )
    fit = build_objective(cfg, data, 5)
    for row in out['policies']:
        actor = LinearActor(
            2, 2, 'diagonal', torch.as_tensor(np.diag(row['params'])), None
        )  # as gradcheck builds it
        assert row['j_hat'] == pytest.approx(fit.objective.evaluate(actor)[0], rel=1e-12)
        actor.zero_grad()
        fit.objective.backward(actor)
        np.testing.assert_allclose(row['grad_hat'], actor.gain.grad.numpy(), rtol=1e-10)


def test_the_averager_is_valued_and_gradchecked_as_it_is_fitted() -> None:
    """
    ``poem value`` and ``poem gradcheck`` work for averager POEM.

    They say that its V̂ is a pessimistic score.
    """
    torch.set_num_threads(1)
    cfg = _config(1).override({'method': 'averager',
                               'averager': {'components': [4], 'centres': 40, 'distil_steps': 0}})
    data = generate(cfg, episodes=60, steps=6, seed=0)
    out = value_prediction(cfg, data, 0)
    assert 'pessimistic' in out['v_hat_is'] and np.isfinite(out['relative_rmse'])
    assert out['integral'].startswith('averager')
    checked = gradcheck(cfg, data, 3, 0)
    fit = build_objective(cfg, data, 0)
    for row in checked['policies']:
        actor = LinearActor(2, 2, 'diagonal', torch.as_tensor(np.diag(row['params'])), None)
        assert row['j_hat'] == pytest.approx(fit.objective.evaluate(actor)[0], rel=1e-12)
        assert np.isfinite(row['angle_deg'])
