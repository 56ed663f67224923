"""
The fitted model.

Representation maps, discrete actions, column layout, persistence, reward units.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
from poem_ros.core.dataset import Transitions
from poem_ros.core.model import (build_columns, dequantize_actions, fit_model, Layout, PoemModel,
                                 quantisation_scale)
from poem_ros.core.policies import LinearActor, MLPActor
from poem_ros.core.representation import Standardizer, StateMap
from poem_ros.core.settings import MixtureSettings
import pytest
import torch


# --- representation ------------------------------------------------------------------------------

def _angles(n: int = 401) -> torch.Tensor:
    """Angles covering (−π, π], both ends of the seam included on the open side's neighbour."""
    theta = torch.linspace(-math.pi, math.pi, n, dtype=torch.float64)[1:]
    return torch.cat(
        [theta, torch.tensor([math.pi, -math.pi + 1e-9, math.pi - 1e-9], dtype=torch.float64)]
    )


def test_state_map_round_trip_over_the_whole_circle() -> None:
    sm = StateMap(3, (1,))
    theta = _angles()
    raw = torch.stack([torch.linspace(-3, 3, theta.numel(), dtype=torch.float64), theta,
                       torch.linspace(5, -5, theta.numel(), dtype=torch.float64)], dim=1)
    model = sm.forward(raw)
    assert sm.model_dim == 4 and model.shape == (theta.numel(), 4)
    # layout: the angle's (cos, sin) pair sits where the angle was, the other columns pass through
    torch.testing.assert_close(model[:, 0], raw[:, 0], rtol=0, atol=0)
    torch.testing.assert_close(model[:, 1], torch.cos(theta), rtol=0, atol=0)
    torch.testing.assert_close(model[:, 2], torch.sin(theta), rtol=0, atol=0)
    torch.testing.assert_close(model[:, 3], raw[:, 2], rtol=0, atol=0)
    back = sm.inverse(model)
    torch.testing.assert_close(back, raw, rtol=0, atol=1e-12)
    assert float(back[:, 1].max()) <= math.pi and float(back[:, 1].min()) > -math.pi
    assert float(back[theta.numel() - 3, 1]) == pytest.approx(math.pi, abs=1e-15)  # θ = π stays π


def test_state_map_inverse_of_an_off_circle_point_keeps_the_angle() -> None:
    sm = StateMap(2, (0,))
    theta = _angles(101)
    raw = torch.stack([theta, torch.full_like(theta, 0.7)], dim=1)
    model = sm.forward(raw)
    for factor in (0.5, 3.0):
        off = model.clone()
        off[:, :2] *= factor
        torch.testing.assert_close(sm.inverse(off), raw, rtol=0, atol=1e-12)


def test_state_map_without_angles_is_the_identity() -> None:
    sm = StateMap(2)
    x = torch.randn(5, 2, dtype=torch.float64)
    assert sm.model_dim == 2 and torch.equal(sm.forward(x), x) and torch.equal(sm.inverse(x), x)
    assert StateMap(2, (0,)).to_dict() == {'state_dim': 2, 'angles': [0], 'dropped': []}


def test_standardizer_round_trip_and_constant_columns() -> None:
    g = torch.Generator().manual_seed(0)
    x = torch.randn(50, 3, dtype=torch.float64, generator=g) * torch.tensor([2.0, 0.01, 1.0]) + 5
    x[:, 2] = 4.0  # a constant column
    sc = Standardizer.fit(x)
    z = sc(x)
    torch.testing.assert_close(
        z[:, :2].mean(0), torch.zeros(2, dtype=torch.float64), rtol=0, atol=1e-12
    )
    torch.testing.assert_close(
        z[:, :2].std(0), torch.ones(2, dtype=torch.float64), rtol=1e-12, atol=0
    )
    assert float(sc.std[2]) == 1.0 and torch.all(z[:, 2] == 0)
    torch.testing.assert_close(sc.inverse(z), x, rtol=1e-14, atol=1e-13)
    part = sc.select(slice(1, 3))
    torch.testing.assert_close(part(x[:, 1:3]), z[:, 1:3], rtol=0, atol=0)


# --- discrete actions ----------------------------------------------------------------------------

def test_dequantize_maps_each_atom_into_its_third() -> None:
    rng = np.random.default_rng(0)
    a = rng.choice([-2.0, 0.0, 2.0], size=(600, 1))
    out = dequantize_actions(a, np.array([-2.0]), np.array([2.0]), rng)
    thirds = {-2.0: (-2.0, -2 / 3), 0.0: (-2 / 3, 2 / 3), 2.0: (2 / 3, 2.0)}
    for atom, (lo, hi) in thirds.items():
        sel = a[:, 0] == atom
        assert sel.sum() > 100
        vals = out[sel, 0]
        assert np.all(vals >= lo - 1e-12) and np.all(vals <= hi + 1e-12)
        # a uniform fill of the whole third, not a point or a sliver
        assert vals.min() < lo + 0.05 and vals.max() > hi - 0.05
        assert abs(vals.mean() - (lo + hi) / 2) < 0.08
    assert np.unique(out).size == out.size  # continuous now


def test_dequantize_leaves_its_input_untouched_and_handles_columns_apart() -> None:
    rng = np.random.default_rng(1)
    a = np.stack([rng.choice([-1.0, 1.0], 200), rng.choice([0.0, 1.0, 2.0, 3.0], 200)], axis=1)
    copy = a.copy()
    out = dequantize_actions(a, np.array([-1.0, -np.inf]), np.array([1.0, np.inf]), rng)
    np.testing.assert_array_equal(a, copy)
    # column 0: halves of [−1, 1]; column 1 has no finite bounds, so quarters of [min, max] = [0,
    # 3]
    assert np.all((out[:, 0] < 0) == (a[:, 0] < 0))
    edges = np.linspace(0.0, 3.0, 5)
    bins = np.searchsorted(edges, out[:, 1], side='right') - 1
    np.testing.assert_array_equal(bins, a[:, 1].astype(int))


def test_quantisation_scale() -> None:
    rng = np.random.default_rng(2)
    low, high = np.array([-2.0]), np.array([2.0])
    assert quantisation_scale(rng.uniform(-2, 2, (300, 1)), low, high) is None
    grid = rng.choice([-2.0, 0.0, 2.0], size=(300, 1))
    np.testing.assert_allclose(quantisation_scale(grid, low, high), [4.0 / 3.0])
    # too few samples per atom to call it quantised
    assert quantisation_scale(grid[:50], low, high) is None
    # one continuous column is enough for None
    both = np.concatenate([grid, rng.normal(size=(300, 1))], axis=1)
    assert quantisation_scale(both, np.array([-2.0, -np.inf]), np.array([2.0, np.inf])) is None


# --- layout and columns --------------------------------------------------------------------------

def test_layout_blocks() -> None:
    lay = Layout(3, 1, False)
    assert (lay.s, lay.a, lay.r, lay.q, lay.cont) == (slice(0, 3), slice(3, 4), 4, 5, None)
    assert (
        lay.block_split == 6
        and lay.s_next == slice(6, 9)
        and lay.dim == 9
        and lay.x_index == [0, 1, 2, 3]
    )
    lay = Layout(2, 2, True)
    assert (
        (lay.r, lay.q, lay.cont, lay.block_split, lay.s_next, lay.dim)
        == (4, 5, 6, 7, slice(7, 9), 9)
    )


def _pendulum_like(n: int = 300, seed: int = 0, discrete: bool = True) -> Transitions:
    rng = np.random.default_rng(seed)
    theta = rng.uniform(-math.pi, math.pi, n)
    omega = rng.uniform(-2, 2, n)
    a = rng.choice([-2.0, 0.0, 2.0], n) if discrete else rng.uniform(-2, 2, n)
    omega2 = omega + 0.05 * (10 * np.sin(theta) + 3 * a)
    theta2 = np.mod(theta + 0.05 * omega2 + math.pi, 2 * math.pi) - math.pi
    r = -(theta ** 2 + 0.1 * omega ** 2 + 0.001 * a ** 2)
    return Transitions(np.stack([theta, omega], 1), a[:, None], r, np.stack([theta2, omega2], 1),
                       np.zeros(n, bool), np.ones(n, bool), np.arange(n))


def test_build_columns_layout_and_dequantisation() -> None:
    data = _pendulum_like()
    sm = StateMap(2, (0,))
    joint, lay = build_columns(
        data,
        sm,
        0.9,
        MixtureSettings(tol=1e-6),
        np.array([-2.0]),
        np.array([2.0]),
        np.random.default_rng(0),
    )
    assert lay == Layout(3, 1, False) and joint.shape == (len(data), lay.dim)
    np.testing.assert_allclose(joint[:, lay.s], sm.forward(torch.as_tensor(data.states)).numpy())
    np.testing.assert_allclose(
        joint[:, lay.s_next], sm.forward(torch.as_tensor(data.next_states)).numpy()
    )
    np.testing.assert_array_equal(joint[:, lay.r], data.rewards)
    # actions dequantised, each inside the third of its atom
    a = joint[:, lay.a.start]
    np.testing.assert_array_equal(
        np.digitize(a, [-2 / 3, 2 / 3]), np.digitize(data.actions[:, 0], [-2 / 3, 2 / 3])
    )
    assert np.unique(a).size == len(data)
    assert np.all(np.isfinite(joint[:, lay.q]))
    raw, _ = build_columns(
        data,
        sm,
        0.9,
        MixtureSettings(tol=1e-6, dequantize=False),
        np.array([-2.0]),
        np.array([2.0]),
        np.random.default_rng(0),
    )
    np.testing.assert_array_equal(raw[:, lay.a.start], data.actions[:, 0])


def test_action_floor_without_dequantisation() -> None:
    data = _pendulum_like(600)
    model, _ = fit_model(
        data,
        StateMap(2, (0,)),
        0.9,
        MixtureSettings(tol=1e-6, components=(6,), dequantize=False),
        np.array([-2.0]),
        np.array([2.0]),
        0,
    )
    j = model.layout.a.start
    std_phys = torch.sqrt(model.mixture.covariances[:, j, j]) * model.scaler.std[j]
    assert torch.all(std_phys >= (4.0 / 3.0) / math.sqrt(12.0) * (1 - 1e-9))


# --- persistence and reward ----------------------------------------------------------------------

def test_to_numpy_from_numpy_round_trip(tmp_path: Path) -> None:
    data = _pendulum_like()
    sm = StateMap(2, (0,))
    model, _ = fit_model(
        data,
        sm,
        0.9,
        MixtureSettings(tol=1e-6, components=(4,)),
        np.array([-2.0]),
        np.array([2.0]),
        0,
    )
    np.savez(tmp_path / 'mixture.npz', **model.to_numpy())
    with np.load(tmp_path / 'mixture.npz') as z:
        back = PoemModel.from_numpy(dict(z))
    assert back.layout == model.layout and back.state_map == model.state_map and back.k == model.k
    torch.manual_seed(0)
    actor = MLPActor(
        sm,
        Standardizer.fit(sm.forward(torch.as_tensor(data.states))),
        1,
        [6],
        'tanh',
        torch.tensor([2.0], dtype=torch.float64),
    )
    s = torch.as_tensor(data.states[:40])
    with torch.no_grad():
        assert torch.equal(back.policy_features(s, actor), model.policy_features(s, actor))
        assert torch.equal(back.reward, model.reward)
        assert torch.equal(back.log_density(s, actor(s)), model.log_density(s, actor(s)))
    assert back.mixture.history == model.mixture.history


@pytest.mark.slow
def test_dirichlet_process_chooses_k_below_its_truncation() -> None:
    data = _pendulum_like()
    sm = StateMap(2, (0,))
    model, scores = fit_model(
        data,
        sm,
        0.9,
        MixtureSettings(tol=1e-6, components=(30,), select_k='dp'),
        np.array([-2.0]),
        np.array([2.0]),
        0,
    )
    again, _ = fit_model(
        data,
        sm,
        0.9,
        MixtureSettings(tol=1e-6, components=(30,), select_k='dp'),
        np.array([-2.0]),
        np.array([2.0]),
        0,
    )
    assert 1 < model.k < 30 and scores == {} and again.k == model.k


def test_reward_vector_is_in_physical_units() -> None:
    rng = np.random.default_rng(3)
    n = 400
    s = rng.uniform(-1, 1, (n, 2))
    a = rng.uniform(-2, 2, (n, 1))
    r = 3.0 * a[:, 0] + 1.0
    s2 = 0.8 * s + 0.2 * a
    data = Transitions(s, a, r, s2, np.zeros(n, bool), np.ones(n, bool), np.arange(n))
    inf = np.full(1, np.inf)
    model, _ = fit_model(
        data, StateMap(2), 0.9, MixtureSettings(tol=1e-6, components=(3,)), -inf, inf, 0
    )
    with torch.no_grad():
        pred = (model.features(torch.as_tensor(s), torch.as_tensor(a)) @ model.reward).numpy()
    # r is exactly linear in a, so every component's regression recovers it: only the ridge blurs
    # it
    np.testing.assert_allclose(pred, r, rtol=0, atol=1e-4 * r.std())
    # and off the training points too (inside the data's box)
    s_new, a_new = rng.uniform(-0.9, 0.9, (30, 2)), rng.uniform(-1.8, 1.8, (30, 1))
    with torch.no_grad():
        pred_new = (
            model.features(torch.as_tensor(s_new), torch.as_tensor(a_new)) @ model.reward
        ).numpy()
    np.testing.assert_allclose(pred_new, 3.0 * a_new[:, 0] + 1.0, rtol=0, atol=1e-4 * r.std())


def _quadratic_reward_model(experts: str) -> tuple[PoemModel, np.ndarray]:
    """
    Return a mixture of r = −(s² + a²) on a band of actions around a = −s.

    As the LQR behaviour logs it.
    """
    rng = np.random.default_rng(5)
    n = 2000
    s = rng.uniform(-1, 1, (n, 1))
    a = -s + 0.2 * rng.normal(size=(n, 1))
    r = -(s ** 2 + a ** 2)[:, 0]
    data = Transitions(s, a, r, 0.5 * s + a, np.zeros(n, bool), np.ones(n, bool), np.arange(n))
    inf = np.full(1, np.inf)
    model, _ = fit_model(
        data,
        StateMap(1),
        0.5,
        MixtureSettings(tol=1e-6, components=(6,), reward_experts=experts),
        -inf,
        inf,
        0,
    )
    return model, r


def test_constant_reward_experts_never_leave_the_logged_rewards() -> None:
    linear, r = _quadratic_reward_model('linear')
    constant, _ = _quadratic_reward_model('constant')
    # (s, a) over a box three times the data's: most of it lies far off the logged band a ≈ −s
    x = torch.as_tensor(np.random.default_rng(0).uniform(-3, 3, (2000, 2)))
    with torch.no_grad():
        lin = (linear.features(x[:, :1], x[:, 1:]) @ linear.reward).numpy()
        const = (constant.features(x[:, :1], x[:, 1:]) @ constant.reward).numpy()
    # the tangent planes promise rewards above every logged one (r ≤ 0 everywhere); the means
    # cannot
    assert lin.max() > 0.1 > r.max()
    assert const.min() >= r.min() and const.max() <= r.max()
    k = constant.k
    assert torch.count_nonzero(constant.reward[k:]) == 0
    torch.testing.assert_close(constant.reward[:k], linear.reward[:k], rtol=0, atol=0)


def test_state_reward_experts_regress_on_the_state_alone() -> None:
    state, _ = _quadratic_reward_model('state')
    linear, _ = _quadratic_reward_model('linear')
    k, cov, ri = state.k, state.mixture.covariances, state.layout.r
    # back from χ's slots to each expert's coefficients w = Σxx⁻¹ slots (standardised units)
    slots = (state.reward[k:] / state.scaler.std[ri]).reshape(k, 2)
    w = torch.linalg.solve(cov[:, :2, :2], slots.unsqueeze(-1)).squeeze(-1)
    assert torch.allclose(w[:, 1], torch.zeros(k, dtype=w.dtype), atol=1e-12)  # flat in the action
    assert torch.allclose(
        w[:, 0], cov[:, 0, ri] / cov[:, 0, 0], rtol=1e-10
    )  # r on s, a marginalised
    assert torch.equal(
        state.reward[:k], linear.reward[:k]
    )  # same component means as the linear experts


def test_reward_experts_survive_the_round_trip(tmp_path: Path) -> None:
    model, _ = _quadratic_reward_model('constant')
    np.savez(tmp_path / 'mixture.npz', **model.to_numpy())
    with np.load(tmp_path / 'mixture.npz') as z:
        back = PoemModel.from_numpy(dict(z))
    assert back.reward_experts == 'constant'
    assert torch.equal(back.reward, model.reward)


def test_policy_features_use_the_actor() -> None:
    rng = np.random.default_rng(4)
    n = 300
    s = rng.uniform(-1, 1, (n, 2))
    a = rng.uniform(-1, 1, (n, 2))
    data = Transitions(
        s, a, -(s**2).sum(1), 0.5 * s + a, np.zeros(n, bool), np.ones(n, bool), np.arange(n)
    )
    inf = np.full(2, np.inf)
    model, _ = fit_model(
        data, StateMap(2), 0.9, MixtureSettings(tol=1e-6, components=(3,)), -inf, inf, 0
    )
    actor = LinearActor(
        2, 2, 'full', torch.tensor([[0.3, -0.2], [0.1, 0.4]], dtype=torch.float64), None
    )
    x = torch.as_tensor(s[:10])
    with torch.no_grad():
        torch.testing.assert_close(
            model.policy_features(x, actor), model.features(x, actor(x)), rtol=0, atol=0
        )
        # inputs are the z-scored (s, a) columns of the joint
        z = model.inputs(x, actor(x))
        torch.testing.assert_close(
            z * model.scaler.std[:4] + model.scaler.mean[:4], torch.cat([x, actor(x)], 1)
        )


def test_mixture_shard_rows_fits_the_same_model() -> None:
    data = _pendulum_like(600)
    sm = StateMap(2, (0,))
    fits = [
        fit_model(
            data,
            sm,
            0.9,
            MixtureSettings(tol=1e-6, components=(4,), shard_rows=rows),
            np.array([-2.0]),
            np.array([2.0]),
            0,
        )[0].mixture
        for rows in (0, 128)
    ]
    assert fits[0].history == pytest.approx(fits[1].history, abs=1e-12)
    assert float((fits[0].means - fits[1].means).abs().max()) <= 1e-9
    assert float((fits[0].covariances - fits[1].covariances).abs().max()) <= 1e-9
