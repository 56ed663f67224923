"""Logged transitions (s, a, r, s', terminated, truncated, episode): the one data type of POEM."""

from __future__ import annotations

from dataclasses import dataclass, fields

import numpy as np
from poem_ros.errors import DataError

__all__ = ['COLUMNS', 'DataError', 'Transitions']


@dataclass(frozen=True)
class Transitions:
    """
    A batch of transitions in physical units, ordered by episode then time.

    ``terminated[i]`` means s'_i is absorbing (no value after it); ``truncated[i]`` means the
    episode was cut after step i (time limit, one-step grid sample) and s'_i still has a value.
    ``episodes[i]`` is a non-decreasing episode index.
    """

    states: np.ndarray
    actions: np.ndarray
    rewards: np.ndarray
    next_states: np.ndarray
    terminated: np.ndarray
    truncated: np.ndarray
    episodes: np.ndarray

    def __post_init__(self) -> None:
        """Coerce dtypes and check shapes and finiteness once, so every consumer can trust them."""
        f = {
            'states': np.asarray(self.states, dtype=np.float64),
            'actions': np.asarray(self.actions, dtype=np.float64),
            'rewards': np.asarray(self.rewards, dtype=np.float64).reshape(-1),
            'next_states': np.asarray(self.next_states, dtype=np.float64),
            'terminated': np.asarray(self.terminated, dtype=bool).reshape(-1),
            'truncated': np.asarray(self.truncated, dtype=bool).reshape(-1),
            'episodes': np.asarray(self.episodes, dtype=np.int64).reshape(-1),
        }
        for key in ('states', 'actions', 'next_states'):
            if f[key].ndim == 1:
                f[key] = f[key].reshape(-1, 1)
            if f[key].ndim != 2:
                raise DataError(f'{key} must be a 2-D array, got shape {f[key].shape}')
        n = f['states'].shape[0]
        for key, value in f.items():
            if value.shape[0] != n:
                raise DataError(f'{key} has {value.shape[0]} rows, states has {n}')
        if f['next_states'].shape[1] != f['states'].shape[1]:
            raise DataError('next_states and states differ in dimension')
        for key in ('states', 'actions', 'rewards', 'next_states'):
            bad = ~np.isfinite(f[key])
            if bad.any():
                rows = np.unique(np.nonzero(bad)[0])
                raise DataError(
                    f'{key} holds NaN or inf in {rows.size} transition(s), first at {rows[0]}'
                )
        for key, value in f.items():
            object.__setattr__(self, key, value)

    def __len__(self) -> int:
        """Return number of transitions."""
        return int(self.states.shape[0])

    @property
    def state_dim(self) -> int:
        """Dimension of a raw state."""
        return int(self.states.shape[1])

    @property
    def action_dim(self) -> int:
        """Dimension of an action."""
        return int(self.actions.shape[1])

    @property
    def episode_starts(self) -> np.ndarray:
        """Boolean mask of the first transition of each episode."""
        start = np.ones(len(self), dtype=bool)
        start[1:] = self.episodes[1:] != self.episodes[:-1]
        return start

    @property
    def num_episodes(self) -> int:
        """Return the number of distinct episodes."""
        return int(self.episode_starts.sum())

    def subset(self, index: np.ndarray) -> Transitions:
        """Rows selected by a boolean mask or index array, in the given order."""
        return Transitions(self.states[index], self.actions[index], self.rewards[index],
                           self.next_states[index], self.terminated[index], self.truncated[index],
                           self.episodes[index])

    @staticmethod
    def concatenate(parts: list[Transitions]) -> Transitions:
        """Join several batches, renumbering episodes so they stay distinct and ordered."""
        if not parts:
            raise DataError('no transitions to concatenate')
        episodes, offset = [], 0
        for p in parts:
            if len(p):
                ep = np.cumsum(p.episode_starts) - 1
                episodes.append(ep + offset)
                offset += int(ep[-1]) + 1
            else:
                episodes.append(p.episodes)
        return Transitions(
            np.concatenate([p.states for p in parts]),
            np.concatenate([p.actions for p in parts]),
            np.concatenate([p.rewards for p in parts]),
            np.concatenate([p.next_states for p in parts]),
            np.concatenate([p.terminated for p in parts]),
            np.concatenate([p.truncated for p in parts]),
            np.concatenate(episodes),
        )

    def to_npz(self, path: str) -> None:
        """Save as a numpy archive with one array per field."""
        with open(path, 'wb') as fh:
            np.savez(fh, states=self.states, actions=self.actions, rewards=self.rewards,
                     next_states=self.next_states, terminated=self.terminated,
                     truncated=self.truncated, episodes=self.episodes)

    @staticmethod
    def from_npz(path: str) -> Transitions:
        """Load what :meth:`to_npz` saved."""
        with np.load(path) as z:
            return Transitions(z['states'], z['actions'], z['rewards'], z['next_states'],
                               z['terminated'], z['truncated'], z['episodes'])


COLUMNS: tuple[str, ...] = tuple(f.name for f in fields(Transitions))
"""The arrays of :class:`Transitions`, in order: what a cache or a copy of them holds."""
