"""
A probabilistic MLP of the dynamics in a mixture's coordinates.

On a nonlinear system (x′ = x + 0.1 (v, −sin x − 0.2 v + u)) it learns what one linear expert
cannot: its held-out one-step error is below the linear mixture's; it is deterministic by its
seed, keeps the mixture's z scale and limits, lets the kinematics set the positions, and says
each epoch's held-out error as it trains.
"""

from __future__ import annotations

import numpy as np
from poem_ros.core.dataset import Transitions
from poem_ros.core.ensemble import EnsembleDynamics, held_out_errors
from poem_ros.core.local_dynamics import fit_local_dynamics, Kinematics
from poem_ros.core.mixture import EMSettings
from poem_ros.core.mlp_dynamics import fit_mlp_dynamics, MLPSettings
from poem_ros.core.representation import StateMap
import torch

_SMALL = MLPSettings(hidden=(32, 32), epochs=60, patience=10, seed=3)


def _pendulum_data(episodes: int, steps: int = 20, seed: int = 0) -> Transitions:
    """Episodes of a damped pendulum under random torque, r = −x′² − 0.01 u²."""
    rng = np.random.default_rng(seed)
    x = np.empty((episodes, steps + 1, 2))
    x[:, 0] = rng.uniform(-2.5, 2.5, (episodes, 2))
    u = rng.uniform(-1, 1, (episodes, steps, 1))
    for t in range(steps):
        q, v = x[:, t, 0], x[:, t, 1]
        acc = -np.sin(q) - 0.2 * v + u[:, t, 0]
        x[:, t + 1, 0], x[:, t + 1, 1] = q + 0.1 * v, v + 0.1 * acc
    s, nxt, u = x[:, :-1].reshape(-1, 2), x[:, 1:].reshape(-1, 2), u.reshape(-1, 1)
    r = -nxt[:, 0] ** 2 - 0.01 * u[:, 0] ** 2
    n = len(s)
    return Transitions(s, u, r, nxt, np.zeros(n, bool), np.zeros(n, bool),
                       np.arange(n) // steps)


def _linear(data: Transitions):
    """One linear expert (k 1): the best a single linear model does."""
    return fit_local_dynamics(data, StateMap(2, ()), 1, np.array([-1.0]), np.array([1.0]),
                              EMSettings(None, 1e-9, 1e-6, 50, 1, 0))


def test_an_mlp_learns_what_one_linear_expert_cannot_and_says_it_on_held_out_data() -> None:
    train, held = _pendulum_data(150), _pendulum_data(30, seed=1)
    base = _linear(train)
    mlp = fit_mlp_dynamics(train, base, _SMALL)
    reward = lambda s, a, nxt: -nxt[:, 0] ** 2 - 0.01 * a[:, 0] ** 2  # noqa: E731
    linear = held_out_errors(EnsembleDynamics(base, [base]), reward, held, 5, 0)
    learned = held_out_errors(EnsembleDynamics(base, [mlp]), reward, held, 5, 0)
    assert learned.one_step < 0.5 * linear.one_step and learned.h_step < linear.h_step
    s, a = torch.as_tensor(held.states[:4]), torch.as_tensor(held.actions[:4])
    nxt, r = mlp.step(s, a)
    assert nxt.shape == (4, 2) and r.shape == (4,) and not nxt.requires_grad


def test_the_same_seed_gives_the_same_member_and_the_kinematics_set_the_positions() -> None:
    data = _pendulum_data(40)
    base = _linear(data)
    first, again = fit_mlp_dynamics(data, base, _SMALL), fit_mlp_dynamics(data, base, _SMALL)
    s, a = torch.as_tensor(data.states[:8]), torch.as_tensor(data.actions[:8])
    assert torch.equal(first.step(s, a)[0], again.step(s, a)[0])
    other = fit_mlp_dynamics(data, base, MLPSettings(hidden=(32, 32), epochs=60, seed=4))
    assert not torch.equal(first.step(s, a)[0], other.step(s, a)[0])
    first.kinematics = Kinematics((0,), (1,), 0.1)
    nxt = first.step(s, a)[0]
    torch.testing.assert_close(nxt[:, 0], s[:, 0] + 0.05 * (s[:, 1] + nxt[:, 1]))
    assert first.state_scale is base.state_scale   # the mixture's coordinates
    big = torch.full((8, 1), 5.0)
    torch.testing.assert_close(first.step(s, big)[0], first.step(s, torch.ones(8, 1))[0])


def test_training_says_every_epoch_and_stops_when_the_held_out_error_stalls() -> None:
    data = _pendulum_data(40)
    base = _linear(data)
    eager = MLPSettings(hidden=(32, 32), epochs=200, patience=3, seed=3)
    told: list[tuple[int, float, float]] = []
    first = fit_mlp_dynamics(data, base, eager, lambda *row: told.append(row))
    assert [e for e, _, _ in told] == list(range(1, len(told) + 1))
    best = [b for _, _, b in told]
    assert best == sorted(best, reverse=True) and all(err >= b for _, err, b in told)
    assert len(told) < eager.epochs   # stopped: 3 epochs without a better held-out error
    assert best[-1] == best[-4] < best[-5] and told[-4][1] == best[-1]
    silent = fit_mlp_dynamics(data, base, eager)
    s, a = torch.as_tensor(data.states[:8]), torch.as_tensor(data.actions[:8])
    assert torch.equal(first.step(s, a)[0], silent.step(s, a)[0])
