"""
Transitions → episode rows in the layout of d3rlpy's MDPDataset, without losing a transition.

d3rlpy reads transition t of an episode as (o_t, a_t, r_t, o_{t+1}); an episode that ends by a
timeout therefore yields one transition fewer than its rows, and a one-step grid sample stored
as one row vanishes. So every segment that does not end in a terminal state gets its last s′
appended as an extra row (action and reward 0, never read) flagged as the timeout; a segment
that ends terminally keeps its rows and flags the terminal. Each transition appears exactly once.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from poem_ros.core.dataset import Transitions

__all__ = ['EpisodeRows', 'episode_rows', 'segment_ends']


@dataclass(frozen=True)
class EpisodeRows:
    """Row arrays for ``d3rlpy.dataset.MDPDataset`` (float32, as d3rlpy stores them)."""

    observations: np.ndarray
    actions: np.ndarray
    rewards: np.ndarray
    terminals: np.ndarray
    timeouts: np.ndarray
    transitions: int

    @property
    def episodes(self) -> int:
        """Return the number of episodes d3rlpy will cut the rows into."""
        return int(np.count_nonzero(self.terminals) + np.count_nonzero(self.timeouts))


def segment_ends(data: Transitions) -> np.ndarray:
    """
    Mask of transitions after which the stream of states breaks.

    Episode end, cut, or s′_i ≠ s_{i+1}.
    """
    n = len(data)
    end = data.terminated | data.truncated
    end[-1] = True
    if n > 1:
        jump = np.any(data.next_states[:-1] != data.states[1:], axis=1) | (
            data.episodes[:-1] != data.episodes[1:]
        )
        end[:-1] |= jump
    return end


def episode_rows(
    data: Transitions, observations: np.ndarray, next_observations: np.ndarray
) -> EpisodeRows:
    """
    Rows for d3rlpy from transitions and their observations.

    The model representation of s and s′.
    """
    n = len(data)
    if observations.shape[0] != n or next_observations.shape[0] != n:
        raise ValueError('observations and next_observations need one row per transition')
    end = segment_ends(data)
    extra = end & ~data.terminated
    before = np.cumsum(extra) - extra
    pos = np.arange(n) + before
    rows = n + int(extra.sum())
    obs = np.zeros((rows, observations.shape[1]), dtype=np.float32)
    act = np.zeros((rows, data.action_dim), dtype=np.float32)
    rew = np.zeros(rows, dtype=np.float32)
    terminals = np.zeros(rows, dtype=np.float32)
    timeouts = np.zeros(rows, dtype=np.float32)
    obs[pos] = observations
    act[pos] = data.actions
    rew[pos] = data.rewards
    terminals[pos[end & data.terminated]] = 1.0
    tail = pos[extra] + 1
    obs[tail] = next_observations[extra]
    timeouts[tail] = 1.0
    return EpisodeRows(obs, act, rew, terminals, timeouts, n)
