"""Transitions: validation, episode bookkeeping, concatenation and the npz round trip."""

from __future__ import annotations

from dataclasses import fields
from pathlib import Path

import numpy as np
from poem_ros.core.dataset import DataError, Transitions
import pytest


def _batch(n: int = 6, episodes: list[int] | None = None, seed: int = 0) -> Transitions:
    rng = np.random.default_rng(seed)
    ep = np.asarray(episodes if episodes is not None else [0] * n)
    term = np.zeros(n, bool)
    term[-1] = True
    return Transitions(
        rng.normal(size=(n, 2)),
        rng.normal(size=(n, 1)),
        rng.normal(size=n),
        rng.normal(size=(n, 2)),
        term,
        np.zeros(n, bool),
        ep,
    )


def _fields(t: Transitions) -> dict[str, np.ndarray]:
    return {f.name: getattr(t, f.name) for f in fields(t)}


def test_dtypes_and_shapes_are_coerced() -> None:
    t = Transitions(
        [0.0, 1.0, 2.0],
        [1, 2, 3],
        [[1], [2], [3]],
        [1.0, 2.0, 3.0],
        [0, 0, 1],
        [0, 0, 0],
        [0, 0, 0],
    )
    assert t.states.shape == (3, 1) and t.actions.shape == (3, 1) and t.rewards.shape == (3,)
    assert t.states.dtype == np.float64 and t.actions.dtype == np.float64
    assert t.terminated.dtype == bool and t.episodes.dtype == np.int64
    assert t.terminated.tolist() == [False, False, True]
    assert len(t) == 3 and t.state_dim == 1 and t.action_dim == 1


@pytest.mark.parametrize('field', ['states', 'actions', 'rewards', 'next_states'])
@pytest.mark.parametrize('bad', [np.nan, np.inf, -np.inf])
def test_non_finite_values_are_rejected_naming_the_field(field: str, bad: float) -> None:
    f = _fields(_batch())
    arr = f[field].copy()
    arr.reshape(arr.shape[0], -1)[3, 0] = bad
    f[field] = arr
    with pytest.raises(
        DataError, match=rf'^{field} holds NaN or inf in 1 transition\(s\), first at 3$'
    ):
        Transitions(**f)


def test_mismatched_lengths_are_rejected() -> None:
    f = _fields(_batch())
    for key in ('actions', 'rewards', 'next_states', 'terminated', 'truncated', 'episodes'):
        g = dict(f)
        g[key] = f[key][:-1]
        with pytest.raises(DataError, match=rf'{key} has 5 rows, states has 6'):
            Transitions(**g)


def test_bad_dimensions_are_rejected() -> None:
    f = _fields(_batch())
    with pytest.raises(DataError, match='next_states and states differ'):
        Transitions(**{**f, 'next_states': np.zeros((6, 3))})
    with pytest.raises(DataError, match='states must be a 2-D array'):
        Transitions(**{**f, 'states': np.zeros((6, 2, 1))})


def test_episode_starts_and_subset() -> None:
    t = _batch(7, [3, 3, 3, 5, 5, 8, 8])
    assert t.episode_starts.tolist() == [True, False, False, True, False, True, False]
    assert t.num_episodes == 3
    sub = t.subset(np.array([5, 6, 0]))
    np.testing.assert_array_equal(sub.states, t.states[[5, 6, 0]])
    np.testing.assert_array_equal(sub.episodes, [8, 8, 3])
    assert sub.terminated.tolist() == [False, True, False]
    mask = t.episodes == 5
    assert len(t.subset(mask)) == 2


def test_concatenate_renumbers_episodes() -> None:
    a = _batch(4, [5, 5, 9, 9], seed=1)
    b = _batch(3, [0, 0, 1], seed=2)
    c = _batch(2, [0, 0], seed=3)  # same ids as b's first episode: must stay distinct
    joined = Transitions.concatenate([a, b, c])
    np.testing.assert_array_equal(joined.episodes, [0, 0, 1, 1, 2, 2, 3, 4, 4])
    assert joined.num_episodes == 5
    np.testing.assert_array_equal(joined.states, np.concatenate([a.states, b.states, c.states]))
    np.testing.assert_array_equal(
        joined.terminated, np.concatenate([a.terminated, b.terminated, c.terminated])
    )
    np.testing.assert_array_equal(
        joined.rewards, np.concatenate([a.rewards, b.rewards, c.rewards])
    )


def test_concatenate_skips_empty_parts_and_refuses_nothing() -> None:
    a = _batch(3, [2, 2, 4])
    empty = a.subset(np.zeros(3, bool))
    assert len(empty) == 0
    joined = Transitions.concatenate([empty, a, empty, a])
    np.testing.assert_array_equal(joined.episodes, [0, 0, 1, 2, 2, 3])
    with pytest.raises(DataError, match='no transitions'):
        Transitions.concatenate([])


def test_npz_round_trip(tmp_path: Path) -> None:
    t = _batch(9, [0, 0, 0, 1, 1, 4, 4, 4, 4])
    path = tmp_path / 'data.npz'
    t.to_npz(str(path))
    back = Transitions.from_npz(str(path))
    for key, value in _fields(t).items():
        got = getattr(back, key)
        assert got.dtype == value.dtype and got.shape == value.shape, key
        np.testing.assert_array_equal(got, value, err_msg=key)


def test_npz_round_trip_without_the_suffix(tmp_path: Path) -> None:
    t = _batch(4, [0, 0, 1, 1])
    path = tmp_path / 'data'
    t.to_npz(str(path))
    np.testing.assert_array_equal(Transitions.from_npz(str(path)).states, t.states)
