"""
Episode rows for d3rlpy.

Every transition kept once, episodes cut where the state stream breaks.
"""

from __future__ import annotations

import numpy as np
from poem_ros.baselines.episodes import episode_rows, segment_ends
from poem_ros.core.dataset import Transitions
import pytest


def chain(lengths: list[int], terminal_last: list[bool], seed: int = 0) -> Transitions:
    """
    Episodes of 1-D states s_{t+1} = s_t + a_t.

    The last step of an episode terminal or truncated.
    """
    rng = np.random.default_rng(seed)
    cols: dict[str, list[np.ndarray]] = {
        k: [] for k in ('s', 'a', 'r', 'n', 'term', 'trunc', 'ep')
    }
    for e, (length, terminal) in enumerate(zip(lengths, terminal_last)):
        a = rng.normal(size=(length, 1))
        s = np.cumsum(np.concatenate([rng.normal(size=(1, 1)), a]), axis=0)
        cols['s'].append(s[:-1])
        cols['a'].append(a)
        cols['r'].append(rng.normal(size=length))
        cols['n'].append(s[1:])
        last = np.arange(length) == length - 1
        cols['term'].append(last & terminal)
        cols['trunc'].append(last & (not terminal))
        cols['ep'].append(np.full(length, e))
    c = {k: np.concatenate(v) for k, v in cols.items()}
    return Transitions(c['s'], c['a'], c['r'], c['n'], c['term'], c['trunc'], c['ep'])


def test_one_step_grid_samples_become_two_row_episodes() -> None:
    data = chain([1] * 5, [False] * 5)
    rows = episode_rows(data, data.states, data.next_states)
    assert rows.observations.shape == (10, 1) and rows.episodes == 5
    np.testing.assert_array_equal(rows.observations[0::2], data.states.astype(np.float32))
    np.testing.assert_array_equal(rows.observations[1::2], data.next_states.astype(np.float32))
    np.testing.assert_array_equal(rows.timeouts, np.tile([0.0, 1.0], 5))
    np.testing.assert_array_equal(rows.rewards[0::2], data.rewards.astype(np.float32))
    assert not rows.terminals.any()


def test_truncated_episodes_get_one_extra_row_and_terminal_ones_none() -> None:
    data = chain([3, 4, 2], [False, True, False])
    rows = episode_rows(data, data.states, data.next_states)
    assert rows.observations.shape[0] == len(data) + 2
    np.testing.assert_array_equal(np.nonzero(rows.timeouts)[0], [3, 10])
    np.testing.assert_array_equal(np.nonzero(rows.terminals)[0], [7])
    f32 = np.float32
    np.testing.assert_array_equal(
        rows.observations[:4, 0], np.r_[data.states[:3, 0], data.next_states[2, 0]].astype(f32)
    )
    np.testing.assert_array_equal(rows.observations[4:8, 0], data.states[3:7, 0].astype(f32))


def test_a_break_in_the_state_stream_starts_a_new_episode() -> None:
    data = chain([4], [False])
    broken = Transitions(
        data.states,
        data.actions,
        data.rewards,
        data.next_states + np.array([[0], [5], [0], [0]]),
        data.terminated,
        data.truncated,
        data.episodes,
    )
    np.testing.assert_array_equal(segment_ends(broken), [False, True, False, True])
    assert episode_rows(broken, broken.states, broken.next_states).episodes == 2


def test_observations_must_match_the_transitions() -> None:
    data = chain([3], [False])
    with pytest.raises(ValueError, match='one row per transition'):
        episode_rows(data, data.states[:2], data.next_states)


def test_d3rlpy_sees_exactly_our_transitions() -> None:
    pytest.importorskip('d3rlpy')
    from d3rlpy.dataset import BasicTransitionPicker
    from poem_ros.baselines.offline_rl import d3rlpy_dataset
    from poem_ros.core.representation import StateMap
    data = chain([1, 1, 3, 4, 2], [False, False, False, True, False])
    dataset, rows = d3rlpy_dataset(data, StateMap(1, ()))
    assert dataset.transition_count == len(data) and len(dataset.episodes) == rows.episodes == 5
    picker = BasicTransitionPicker()
    seen = [picker(ep, t) for ep in dataset.episodes for t in range(ep.transition_count)]
    np.testing.assert_allclose([t.observation[0] for t in seen], data.states[:, 0], rtol=1e-6)
    np.testing.assert_allclose([t.action[0] for t in seen], data.actions[:, 0], rtol=1e-6)
    np.testing.assert_allclose([t.reward[0] for t in seen], data.rewards, rtol=1e-6)
    live = ~data.terminated
    np.testing.assert_allclose(
        np.array([t.next_observation[0] for t in seen])[live], data.next_states[live, 0], rtol=1e-6
    )
    np.testing.assert_array_equal([t.terminal for t in seen], data.terminated.astype(float))
