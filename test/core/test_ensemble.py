"""
The ensemble of dynamics: its mean, the members' spread, held-out errors and the penalty's weight.

On a linear system where one linear expert is the exact model, bootstrap members agree with each
other and with the truth (spread and errors ≈ 0); members that differ by known amounts part by
exactly those amounts; the weight is the slope of the return error on the spread.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from poem_ros.core.dataset import Transitions
from poem_ros.core.ensemble import (calibrate_penalty, EnsembleDynamics, held_out_errors,
                                    HeldOutErrors)
from poem_ros.core.local_dynamics import fit_local_dynamics, Kinematics, LocalDynamics
from poem_ros.core.mixture import EMSettings
from poem_ros.core.representation import StateMap
from poem_ros.core.rollout import fit_quadratic_reward, RolloutObjective
import pytest
import torch

A = np.array([[1.0, 0.1], [0.0, 0.95]])
B = np.array([[0.005], [0.1]])


def _linear_data(episodes: int = 100, steps: int = 20, seed: int = 0) -> Transitions:
    """Episodes of x′ = Ax + Bu under random u, r = −x′ᵀx′ − 0.01 u²: each step from the last."""
    rng = np.random.default_rng(seed)
    x = np.empty((episodes, steps + 1, 2))
    x[:, 0] = rng.uniform(-1, 1, (episodes, 2))
    u = rng.uniform(-1, 1, (episodes, steps, 1))
    for t in range(steps):
        x[:, t + 1] = x[:, t] @ A.T + u[:, t] @ B.T
    s, nxt, u = x[:, :-1].reshape(-1, 2), x[:, 1:].reshape(-1, 2), u.reshape(-1, 1)
    r = -(nxt ** 2).sum(1) - 0.01 * u[:, 0] ** 2
    n = len(s)
    return Transitions(s, u, r, nxt, np.zeros(n, bool), np.zeros(n, bool),
                       np.arange(n) // steps)


def _fit(data: Transitions, seed: int = 0) -> LocalDynamics:
    """One linear expert: the exact model of a linear system."""
    em = EMSettings(None, 1e-9, 1e-6, 50, 1, seed)
    return fit_local_dynamics(data, StateMap(2, ()), 1, np.array([-1.0]), np.array([1.0]), em)


@dataclass
class _Shifted:
    """A member that predicts the base's next state moved by a fixed raw offset."""

    base: LocalDynamics
    offset: torch.Tensor
    kinematics: Kinematics | None = None

    def step(self, s: torch.Tensor, a: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        nxt, r = self.base.step(s, a)
        return nxt + self.offset, r


@pytest.fixture(scope='module')
def linear() -> tuple[Transitions, LocalDynamics]:
    data = _linear_data()
    return data, _fit(data)


def test_members_of_an_exact_model_agree_and_their_mean_is_the_truth(linear) -> None:
    data, base = linear
    ens = EnsembleDynamics(base, [_fit(data.subset(np.arange(len(data)) % 3 != k), k)
                                  for k in range(3)])
    s, a = torch.as_tensor(data.states[:100]), torch.as_tensor(data.actions[:100])
    with torch.no_grad():
        mean, _, spread = ens.step_and_spread(s, a)
    np.testing.assert_allclose(mean.numpy(), data.next_states[:100], atol=1e-6)
    assert float(spread.max()) < 1e-4
    assert ens.one_step_error(data) < 1e-9


def test_the_spread_is_the_farthest_members_distance_from_the_mean(linear) -> None:
    data, base = linear
    up = torch.tensor([0.3, 0.0], dtype=torch.float64)
    ens = EnsembleDynamics(base, [_Shifted(base, up), _Shifted(base, -up), _Shifted(base, 0 * up)])
    s, a = torch.as_tensor(data.states[:5]), torch.as_tensor(data.actions[:5])
    with torch.no_grad():
        mean, _, spread = ens.step_and_spread(s, a)
    np.testing.assert_allclose(mean.numpy(), base.step(s, a)[0].numpy(), atol=1e-12)
    expected = 0.3 / float(base.state_scale.std[0])   # z units of the base's scale
    np.testing.assert_allclose(spread.numpy(), expected, rtol=1e-6)


def test_a_single_member_has_no_spread(linear) -> None:
    data, base = linear
    ens = EnsembleDynamics(base, [base])
    s, a = torch.as_tensor(data.states[:5]), torch.as_tensor(data.actions[:5])
    assert float(ens.spread(s, a).abs().max()) == 0.0


def test_held_out_errors_of_the_exact_model_are_zero_and_windows_stay_in_episodes(linear) -> None:
    data, base = linear
    reward, _ = fit_quadratic_reward(base, data, 1e-10)
    errors = held_out_errors(EnsembleDynamics(base, [base]), reward, data, 5, seed=0, count=50)
    assert errors.steps == 5 and errors.return_error.size == 50
    assert errors.one_step < 1e-10 and errors.h_step < 1e-10
    assert float(errors.return_error.max()) < 1e-6
    long = held_out_errors(EnsembleDynamics(base, [base]), reward, data, 500, seed=0)
    assert long.steps == 20   # at most the longest episode


def test_the_weight_matches_the_typical_return_error_where_the_spread_witnesses_it() -> None:
    spread = np.linspace(0.1, 2.0, 41)
    errors = HeldOutErrors(0.0, 0.0, 5, 3.0 * spread, spread)
    weight, witness = calibrate_penalty(errors)
    assert weight == pytest.approx(3.0) and witness == pytest.approx(1.0)
    falling = HeldOutErrors(0.0, 0.0, 5, 5.0 - spread, spread)
    assert calibrate_penalty(falling) == (0.0, pytest.approx(-1.0))
    flat = HeldOutErrors(0.0, 0.0, 5, spread, np.zeros_like(spread))
    assert calibrate_penalty(flat) == (0.0, 0.0)


def test_the_objective_pays_the_weighted_spread_per_step(linear) -> None:
    data, base = linear
    reward, _ = fit_quadratic_reward(base, data, 1e-10)
    up = torch.tensor([0.3, 0.0], dtype=torch.float64)
    ens = EnsembleDynamics(base, [_Shifted(base, up), _Shifted(base, -up)])
    s0 = torch.as_tensor(data.states[:8])
    far = -1e9   # the trust region's floor far below: only the ensemble's penalty is paid
    plain = RolloutObjective(ens, reward, s0, 0.9, 4, far, 1.0, 1.0, 0.0)
    paid = RolloutObjective(ens, reward, s0, 0.9, 4, far, 1.0, 1.0, 2.0)
    actor = torch.nn.Linear(2, 1).double()
    u = 0.3 / float(base.state_scale.std[0])
    expected = 2.0 * u * sum(0.9 ** t for t in range(4))
    assert plain.evaluate(actor) - paid.evaluate(actor) == pytest.approx(expected, rel=1e-6)
