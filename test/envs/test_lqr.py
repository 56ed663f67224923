"""LQR closed forms against Monte-Carlo rollouts and finite differences."""

from __future__ import annotations

import numpy as np
from poem_ros.envs.lqr import (expected_return, expected_return_gradient, InitialStates, lqr_step,
                               LQRParams, optimal_gain, policy_value_matrix, thesis_params)
from poem_ros.envs.systems import make_system
from poem_ros.errors import UnstableGainError
from poem_ros.settings import load_setup
import pytest

GAMMA = 0.5


def _thesis_gains(rng: np.random.Generator, n: int) -> list[np.ndarray]:
    """Diagonal gains k1 ~ N(-1.2, 0.3), k2 ~ N(-1.1, 0.3), as in the thesis."""
    return [np.diag([rng.normal(-1.2, 0.3), rng.normal(-1.1, 0.3)]) for _ in range(n)]


def _full_gain(rng: np.random.Generator) -> np.ndarray:
    """
    Return a dense gain near the thesis's draw.

    So off-diagonal derivatives are exercised too.
    """
    return np.diag([-1.2, -1.1]) + rng.normal(0.0, 0.3, (2, 2))


def test_from_config_reads_row_major():
    """The LQR parameters reshape the config's row-major lists."""
    cfg = load_setup(overrides={'system': {'name': 'lqr', 'A': [1.0, 2.0, 3.0, 4.0]}})
    p = LQRParams.from_config(cfg.system)
    np.testing.assert_array_equal(p.A, [[1.0, 2.0], [3.0, 4.0]])
    np.testing.assert_array_equal(p.Q, np.diag([0.4, 0.8]))
    assert p.A.dtype == np.float64 and p.state_dim == 2 and p.action_dim == 2


def test_step():
    """lqr_step is x' = Ax + Bu with r = -(xᵀQx + uᵀRu)."""
    p = thesis_params()
    x = np.array([[1.0, -2.0], [0.5, 0.0]])
    u = np.array([[0.3, 0.1], [-1.0, 2.0]])
    nxt, r = lqr_step(p, x, u)
    np.testing.assert_allclose(nxt, x @ p.A.T + u @ p.B.T, atol=1e-15)
    np.testing.assert_allclose(r, [-(0.4 + 3.2 + 0.09 + 0.01), -(0.1 + 1.0 + 4.0)], atol=1e-15)


@pytest.mark.parametrize('gain_seed', [0, 1, 2])
def test_value_matrix_matches_monte_carlo(gain_seed):
    """V(x) = -xᵀPx equals a 60-step discounted rollout sum to 1e-9 relative."""
    p = thesis_params()
    K = _full_gain(np.random.default_rng(gain_seed))
    P = policy_value_matrix(p, K, GAMMA)
    x0 = np.array([[1.0, 0.0], [0.0, 1.0], [0.7, -1.3], [-2.0, 0.4]])
    x, total = x0.copy(), np.zeros(x0.shape[0])
    for t in range(60):
        x, r = lqr_step(p, x, x @ K.T)
        total += GAMMA ** t * r
    np.testing.assert_allclose(total, -np.einsum('ni,ij,nj->n', x0, P, x0), rtol=1e-9)


def test_unstable_gain_raises():
    """A gain with sqrt(γ)ρ(A+BK) ≥ 1 raises UnstableGainError (a ValueError)."""
    p = thesis_params()
    with pytest.raises(UnstableGainError):
        policy_value_matrix(p, np.diag([0.3, 0.0]), GAMMA)
    with pytest.raises(ValueError):
        expected_return(p, np.diag([0.3, 0.0]), GAMMA, InitialStates('fixed', points=[[1.0, 1.0]]))


def test_second_moments():
    """E[xxᵀ] of the box and of fixed points, and what sample draws."""
    box = InitialStates('uniform', low=[-1.0, 0.0], high=[1.0, 2.0])
    samples = box.sample(np.random.default_rng(0), 200000)
    np.testing.assert_allclose(
        samples.T @ samples / samples.shape[0], box.second_moment(), atol=1e-2
    )
    pts = InitialStates('fixed', points=[[1.0, 2.0], [3.0, -1.0]])
    np.testing.assert_allclose(pts.second_moment(), [[5.0, -0.5], [-0.5, 2.5]])
    drawn = pts.sample(np.random.default_rng(0), 10)
    assert drawn.shape == (10, 2) and set(map(tuple, drawn)) <= {(1.0, 2.0), (3.0, -1.0)}


def test_initial_states_of_the_lqr_system():
    """µ0 of the truth: fixed points, the uniform box, and data's start box for kind 'data'."""
    cfg = load_setup(overrides={'system': {'name': 'lqr'},
                                'initial_state': {'kind': 'fixed', 'value': [1.0, 2.0, 3.0, 4.0]}})
    np.testing.assert_array_equal(
        make_system(cfg).initial_states().points, [[1.0, 2.0], [3.0, 4.0]]
    )
    cfg = load_setup(
        overrides={
            'system': {'name': 'lqr'},
            'initial_state': {'kind': 'uniform', 'low': [-2.0, -1.0]},
        }
    )
    init = make_system(cfg).initial_states()
    assert init.kind == 'uniform' and list(init.low) == [-2.0, -1.0]
    cfg = load_setup(overrides={'system': {'name': 'lqr'}, 'initial_state': {'kind': 'data'},
                                'data': {'initial_low': [-0.5, -0.5], 'initial_high': [0.5, 0.5]}})
    init = make_system(cfg).initial_states()
    assert init.kind == 'uniform' and list(init.high) == [0.5, 0.5]


@pytest.mark.parametrize('init', [
    InitialStates('uniform', low=[-1.0, -1.0], high=[1.0, 1.0]),
    InitialStates('uniform', low=[0.0, -0.5], high=[2.0, 1.0]),
    InitialStates('fixed', points=[[1.0, -0.5], [0.2, 0.9], [-1.5, 0.3]]),
])
def test_gradient_matches_central_differences(init):
    """The closed-form dJ/dK equals central differences of J to 1e-6 relative."""
    p = thesis_params()
    rng = np.random.default_rng(3)
    for K in [_full_gain(rng) for _ in range(4)] + _thesis_gains(rng, 2):
        grad = expected_return_gradient(p, K, GAMMA, init)
        fd = np.zeros_like(K)
        eps = 1e-5
        for i in range(K.shape[0]):
            for j in range(K.shape[1]):
                d = np.zeros_like(K)
                d[i, j] = eps
                fd[i, j] = (expected_return(p, K + d, GAMMA, init)
                            - expected_return(p, K - d, GAMMA, init)) / (2 * eps)
        assert grad.shape == K.shape
        np.testing.assert_allclose(grad, fd, rtol=1e-6, atol=1e-6 * np.abs(fd).max())


def test_gradient_on_non_square_system():
    """The gradient formula holds for a 3-state, 1-action system and γ = 0.9."""
    rng = np.random.default_rng(4)
    p = LQRParams(
        A=np.array([[1.0, 0.2, 0.0], [0.0, 0.9, 0.3], [0.1, 0.0, 1.1]]),
        B=np.array([[1.0], [0.0], [0.5]]),
        Q=np.diag([1.0, 0.5, 0.2]),
        R=np.array([[0.3]]),
    )
    init = InitialStates('uniform', low=-np.ones(3), high=np.ones(3))
    K = np.array([[-0.4, 0.1, -0.6]]) + rng.normal(0, 0.05, (1, 3))
    grad = expected_return_gradient(p, K, 0.9, init)
    eps = 1e-5
    fd = np.array([[
        (expected_return(p, K + eps * e, 0.9, init) - expected_return(p, K - eps * e, 0.9, init))
        / (2 * eps)
        for e in np.eye(3)
    ]])
    np.testing.assert_allclose(grad, fd, rtol=1e-6)


def test_optimal_gain_is_stationary_and_best():
    """K* has zero gradient, its P is the Riccati P, and it beats random stable gains."""
    p = thesis_params()
    init = InitialStates('uniform', low=[-1.0, -1.0], high=[1.0, 1.0])
    K_star, P_star = optimal_gain(p, GAMMA)
    np.testing.assert_allclose(policy_value_matrix(p, K_star, GAMMA), P_star, rtol=1e-10)
    grad = expected_return_gradient(p, K_star, GAMMA, init)
    assert np.abs(grad).max() < 1e-10
    J_star = expected_return(p, K_star, GAMMA, init)
    rng = np.random.default_rng(5)
    for K in [_full_gain(rng) for _ in range(20)] + _thesis_gains(rng, 20):
        assert expected_return(p, K, GAMMA, init) <= J_star + 1e-12
