"""The q column (docs/method.md §2): Monte-Carlo returns-to-go and fitted evaluation."""

from __future__ import annotations

import numpy as np
from poem_ros.core.dataset import Transitions
from poem_ros.core.qvalues import estimate_q, fitted_evaluation, returns_to_go
import pytest

GAMMA = 0.9


def _hand_returns(
    rewards: np.ndarray, episodes: np.ndarray, gamma: float, tail: np.ndarray | None
) -> np.ndarray:
    """q_t = Σ_{j≥t} γ^(j−t) r_j + γ^(T−t) tail_{T−1}, one plain loop per episode."""
    q = np.zeros(len(rewards))
    for ep in np.unique(episodes):
        idx = np.flatnonzero(episodes == ep)
        end = idx[-1]
        for t in idx:
            total = 0.0
            for j in range(t, end + 1):
                total += gamma ** (j - t) * rewards[j]
            if tail is not None:
                total += gamma ** (end + 1 - t) * tail[end]
            q[t] = total
    return q


def _episodes() -> tuple[np.ndarray, np.ndarray]:
    lengths = [4, 1, 6]
    episodes = np.repeat(np.arange(3), lengths)
    rewards = np.random.default_rng(0).normal(size=episodes.size)
    return rewards, episodes


def test_returns_to_go_without_tail() -> None:
    rewards, episodes = _episodes()
    q = returns_to_go(rewards, episodes, GAMMA)
    np.testing.assert_allclose(
        q, _hand_returns(rewards, episodes, GAMMA, None), rtol=1e-12, atol=1e-12
    )
    # the last step of every episode is just its reward: nothing leaks across episode boundaries
    ends = [3, 4, 10]
    np.testing.assert_allclose(q[ends], rewards[ends], rtol=0, atol=1e-15)


def test_returns_to_go_with_tail_values_at_episode_ends() -> None:
    rewards, episodes = _episodes()
    tail = np.zeros(rewards.size)
    tail[[3, 4, 10]] = [5.0, -2.0, 10.0]
    q = returns_to_go(rewards, episodes, GAMMA, tail)
    np.testing.assert_allclose(
        q, _hand_returns(rewards, episodes, GAMMA, tail), rtol=1e-12, atol=1e-12
    )
    # e.g. the first step of the 6-step episode sees the tail discounted six times
    want0 = sum(GAMMA ** j * rewards[5 + j] for j in range(6)) + GAMMA ** 6 * 10.0
    assert q[5] == pytest.approx(want0, rel=1e-12)
    assert q[4] == pytest.approx(rewards[4] + GAMMA * -2.0, rel=1e-12)


def test_returns_to_go_with_non_consecutive_episode_ids() -> None:
    rewards, _ = _episodes()
    episodes = np.repeat([7, 2, 9], [4, 1, 6])
    np.testing.assert_allclose(
        returns_to_go(rewards, episodes, GAMMA),
        _hand_returns(rewards, episodes, GAMMA, None),
        rtol=1e-12,
        atol=1e-12,
    )


@pytest.mark.parametrize('gamma', [0.5, 0.9])
def test_fitted_evaluation_of_a_constant_cost_converges_to_the_geometric_sum(gamma: float) -> None:
    rng = np.random.default_rng(1)
    s = rng.normal(size=(60, 2))
    r = -np.ones(60)
    term = np.zeros(60, bool)
    errors = []
    for iterations in (0, 1, 5, 20, 200):
        q = fitted_evaluation(s, s, r, term, gamma, iterations)
        # exactly the partial geometric sum −Σ_{i≤N} γ^i (all q stay equal)
        np.testing.assert_allclose(q, -(1 - gamma ** (iterations + 1)) / (1 - gamma), rtol=1e-12)
        errors.append(float(np.abs(q + 1 / (1 - gamma)).max()))
    assert all(b < a for a, b in zip(errors, errors[1:]))
    assert errors[-1] < 1e-7


def test_fitted_evaluation_terminated_transitions_get_their_reward() -> None:
    rng = np.random.default_rng(2)
    s = rng.normal(size=(40, 2))
    r = rng.normal(size=40)
    term = np.zeros(40, bool)
    term[::3] = True
    q = fitted_evaluation(s, rng.normal(size=(40, 2)), r, term, 0.9, 15)
    np.testing.assert_array_equal(q[term], r[term])
    assert np.all(np.abs(q[~term] - r[~term]) > 0)


def test_fitted_evaluation_averages_the_nearest_states() -> None:
    """One sweep: q = r + γ · mean of r over the nearest logged states of s′."""
    s = np.arange(10, dtype=float)[:, None]
    r = np.arange(10, dtype=float)
    s_next = np.full((10, 1), 4.2)  # nearest three states: 4, 5, 3
    q = fitted_evaluation(s, s_next, r, np.zeros(10, bool), 0.5, 1, neighbours=3)
    np.testing.assert_allclose(q, r + 0.5 * 4.0)


def test_estimate_q_chooses_by_episode_length() -> None:
    rng = np.random.default_rng(3)
    n = 60
    s = rng.normal(size=(n, 2))
    r = -np.ones(n)
    one_step = Transitions(
        s, np.zeros((n, 1)), r, s, np.zeros(n, bool), np.ones(n, bool), np.arange(n)
    )
    np.testing.assert_allclose(estimate_q(one_step, s, s, 0.9, 'auto', 30),
                               fitted_evaluation(s, s, r, one_step.terminated, 0.9, 30))
    # long terminated episodes: plain discounted returns, no tail
    ep = np.repeat(np.arange(3), 20)
    term = np.zeros(n, bool)
    term[[19, 39, 59]] = True
    long = Transitions(s, np.zeros((n, 1)), r, s, term, np.zeros(n, bool), ep)
    np.testing.assert_allclose(
        estimate_q(long, s, s, 0.9, 'auto'), _hand_returns(r, ep, 0.9, None), rtol=1e-12
    )
    with pytest.raises(ValueError, match='qvalue.kind'):
        estimate_q(long, s, s, 0.9, 'td')
