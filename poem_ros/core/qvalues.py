"""
The q column of POEM's dataset: a behaviour action-value estimate that only shapes the mixture.

Episodes give Monte-Carlo discounted returns-to-go; a truncated tail is bootstrapped with a fitted
value, a terminated one is not. One-step data (a grid) gets fitted evaluation: a few sweeps of
q ← r + γ (1 − terminated) V(s′), V(s′) the mean q of the nearest logged states (the behaviour's
action average).
"""

from __future__ import annotations

import numpy as np
from poem_ros.core.dataset import Transitions
from scipy.signal import lfilter
from sklearn.neighbors import NearestNeighbors

__all__ = ['returns_to_go', 'fitted_evaluation', 'estimate_q']


def returns_to_go(rewards: np.ndarray, episodes: np.ndarray, gamma: float,
                  tail: np.ndarray | None = None) -> np.ndarray:
    """Discounted sum of rewards from each step to its episode's end, plus γ^(T−t) tail value."""
    r = np.asarray(rewards, dtype=np.float64)
    q = np.empty_like(r)
    bounds = np.flatnonzero(np.r_[True, episodes[1:] != episodes[:-1], True])
    for lo, hi in zip(bounds[:-1], bounds[1:]):
        seg = r[lo:hi][::-1].copy()
        if tail is not None:
            seg[0] += gamma * tail[hi - 1]
        q[lo:hi] = lfilter([1.0], [1.0, -gamma], seg)[::-1]
    return q


def fitted_evaluation(features: np.ndarray, next_features: np.ndarray, rewards: np.ndarray,
                      terminated: np.ndarray, gamma: float, iterations: int,
                      neighbours: int = 10) -> np.ndarray:
    """Behaviour evaluation by nearest-neighbour fitted iteration; returns q per transition."""
    nn = NearestNeighbors(n_neighbors=min(neighbours, len(features))).fit(features)
    idx = nn.kneighbors(next_features, return_distance=False)
    cont = gamma * (~np.asarray(terminated, dtype=bool))
    q = np.asarray(rewards, dtype=np.float64).copy()
    for _ in range(iterations):
        q = rewards + cont * q[idx].mean(1)
    return q


def estimate_q(data: Transitions, state_features: np.ndarray, next_state_features: np.ndarray,
               gamma: float, kind: str = 'auto', iterations: int = 30) -> np.ndarray:
    """
    Return q for every transition: 'montecarlo', 'fitted', or 'auto'.

    Fitted for one-step data.
    """
    if kind not in ('auto', 'montecarlo', 'fitted'):
        raise ValueError(f'qvalue.kind must be auto, montecarlo or fitted, got {kind!r}')
    mean_length = len(data) / max(1, data.num_episodes)
    fitted = fitted_evaluation(state_features, next_state_features, data.rewards, data.terminated,
                               gamma, iterations)
    if kind == 'fitted' or (kind == 'auto' and mean_length < 5):
        return fitted
    nn = NearestNeighbors(n_neighbors=min(10, len(data))).fit(state_features)
    tail_idx = nn.kneighbors(next_state_features, return_distance=False)
    tail = np.where(data.terminated, 0.0, fitted[tail_idx].mean(1))
    ends = np.r_[data.episodes[1:] != data.episodes[:-1], True]
    return returns_to_go(data.rewards, data.episodes, gamma, np.where(ends, tail, 0.0))
