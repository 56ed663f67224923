"""Tests of topics -> transitions alignment on hand-made arrays (no bag files)."""

from __future__ import annotations

import importlib

import numpy as np
from poem_ros.bags.align import align, StateStream, Stream
from poem_ros.bags.layout import EpisodeEvent
from poem_ros.envs.systems import make_system
from poem_ros.errors import ConfigError
from poem_ros.settings import load_setup
import pytest

DT = 50_000_000
GAP = 1_000_000_000


def _episodes(
    rng: np.random.Generator, lengths: list[int], ds: int = 2, da: int = 1
) -> list[dict]:
    """Random episodes: states (T+1, ds), actions (T, da), rewards (T,)."""
    return [
        {'s': rng.normal(size=(t + 1, ds)), 'a': rng.normal(size=(t, da)), 'r': rng.normal(size=t)}
        for t in lengths
    ]


def _streams(eps: list[dict], ends: list[list[int]]) -> tuple[StateStream, Stream, Stream]:
    """
    Arrays as the layout publishes them.

    Bag time = stamp, reward and events with their state.
    """
    stamps, states, efforts, rt, rv, et, ev = [], [], [], [], [], [], []
    t = 0
    for i, (ep, end) in enumerate(zip(eps, ends, strict=True)):
        for k, s in enumerate(ep['s']):
            stamps.append(t)
            states.append(s)
            efforts.append(ep['a'][k - 1] if k else np.empty(0))
            if k:
                rt.append(t)
                rv.append(np.array([ep['r'][k - 1]]))
            if k == 0:
                et.append(t)
                ev.append(np.array([i, EpisodeEvent.START]))
            t += DT
        t -= DT
        for e in end:
            et.append(t)
            ev.append(np.array([i, e]))
        t += GAP
    st = np.array(stamps, np.int64)
    return (StateStream(st, st.copy(), np.array(states), efforts),
            Stream(np.array(rt, np.int64), rv), Stream(np.array(et, np.int64), ev))


def _expected(eps: list[dict]) -> dict[str, np.ndarray]:
    """Concatenated fields of the episodes, for comparison."""
    return {'states': np.concatenate([e['s'][:-1] for e in eps]),
            'actions': np.concatenate([e['a'] for e in eps]),
            'rewards': np.concatenate([e['r'] for e in eps]),
            'next_states': np.concatenate([e['s'][1:] for e in eps]),
            'episodes': np.concatenate([np.full(len(e['r']), i) for i, e in enumerate(eps)])}


@pytest.fixture
def cfg() -> dict:
    """Return the default (pendulum) config."""
    return load_setup()


def test_events_keep_terminated_and_truncated_apart(cfg: dict) -> None:
    rng = np.random.default_rng(0)
    eps = _episodes(rng, [4, 2, 3])
    ends = [[EpisodeEvent.TERMINATED], [EpisodeEvent.TRUNCATED],
            [EpisodeEvent.TERMINATED, EpisodeEvent.TRUNCATED]]
    js, rew, ev = _streams(eps, ends)
    tr, problems = align(js, cfg, rewards=rew, events=ev)
    assert problems == []
    for key, value in _expected(eps).items():
        assert np.array_equal(getattr(tr, key), value), key
    assert np.flatnonzero(tr.terminated).tolist() == [3, 8]
    assert np.flatnonzero(tr.truncated).tolist() == [5, 8]


def test_without_episode_topic_splits_on_empty_effort_and_stamp_jump(cfg: dict) -> None:
    rng = np.random.default_rng(1)
    eps = _episodes(rng, [3, 2, 4])
    js, rew, _ = _streams(eps, [[EpisodeEvent.TERMINATED]] * 3)
    efforts = list(js.efforts)
    efforts[7] = np.array([0.5])  # episode 2 starts with an effort: only the stamp gap splits it
    js = StateStream(js.stamps, js.times, js.states, efforts)
    tr, problems = align(js, cfg, rewards=rew)
    assert problems == []
    assert tr.episodes.tolist() == [0, 0, 0, 1, 1, 2, 2, 2, 2]
    assert not tr.terminated.any()
    assert np.flatnonzero(tr.truncated).tolist() == [2, 4, 8]
    assert np.array_equal(tr.actions, _expected(eps)['actions'])


def test_backwards_stamp_splits_and_is_reported(cfg: dict) -> None:
    rng = np.random.default_rng(2)
    eps = _episodes(rng, [5])
    js, rew, _ = _streams(eps, [[EpisodeEvent.TRUNCATED]])
    stamps = js.stamps.copy()
    stamps[3] = stamps[1]
    tr, problems = align(StateStream(stamps, js.times, js.states, js.efforts), cfg, rewards=rew)
    assert tr.episodes.tolist() == [0, 0, 1, 1]
    assert any('not after the previous' in p for p in problems)


def test_out_of_order_stamp_with_events_drops_transition(cfg: dict) -> None:
    rng = np.random.default_rng(3)
    eps = _episodes(rng, [5])
    js, rew, ev = _streams(eps, [[EpisodeEvent.TERMINATED]])
    stamps = js.stamps.copy()
    stamps[2] = stamps[1]
    tr, problems = align(
        StateStream(stamps, js.times, js.states, js.efforts), cfg, rewards=rew, events=ev
    )
    assert len(tr) == 4
    assert tr.episodes.tolist() == [0, 1, 1, 1]
    assert tr.truncated.tolist() == [True, False, False, False]
    assert tr.terminated.tolist() == [False, False, False, True]
    assert any('1 x joint_states stamp(s) not after' in p for p in problems)


def test_nan_state_is_dropped_and_reported(cfg: dict) -> None:
    rng = np.random.default_rng(4)
    eps = _episodes(rng, [6])
    js, rew, ev = _streams(eps, [[EpisodeEvent.TERMINATED]])
    x = js.states.copy()
    x[3, 1] = np.nan
    tr, problems = align(
        StateStream(js.stamps, js.times, x, js.efforts), cfg, rewards=rew, events=ev
    )
    assert len(tr) == 4 and np.isfinite(tr.states).all()
    assert tr.episodes.tolist() == [0, 0, 1, 1]
    assert tr.truncated.tolist() == [False, True, False, False]
    assert tr.terminated.tolist() == [False, False, False, True]
    assert any('1 x joint_states message(s) with NaN/inf state' == p for p in problems)
    assert any('split by dropped transitions' in p for p in problems)


def test_bad_efforts_and_defects_are_counted(cfg: dict) -> None:
    rng = np.random.default_rng(5)
    eps = _episodes(rng, [8])
    js, rew, ev = _streams(eps, [[EpisodeEvent.TRUNCATED]])
    efforts = list(js.efforts)
    efforts[2] = np.array([np.inf])
    efforts[4] = np.array([1.0, 2.0])
    defects = [''] * 9
    defects[6] = 'joint names unknown'
    tr, problems = align(StateStream(js.stamps, js.times, js.states, efforts, defects), cfg,
                         rewards=rew, events=ev)
    assert len(tr) == 8 - 4
    text = '\n'.join(problems)
    assert '1 x effort(s) with NaN/inf' in text
    assert '1 x effort(s) of wrong length (expected 1)' in text
    assert '1 x joint_states message(s) unusable: joint names unknown' in text


def test_reward_count_mismatch_drops_transition(cfg: dict) -> None:
    rng = np.random.default_rng(6)
    eps = _episodes(rng, [5])
    js, rew, ev = _streams(eps, [[EpisodeEvent.TRUNCATED]])
    times = np.delete(rew.times, 1)
    values = [v for i, v in enumerate(rew.values) if i != 1]
    times = np.insert(times, 3, times[2] + 1)
    values.insert(3, np.array([9.0]))
    tr, problems = align(js, cfg, rewards=Stream(times, values), events=ev)
    assert len(tr) == 3
    assert np.array_equal(tr.rewards, eps[0]['r'][[0, 2, 4]])
    assert any(p.startswith('2 x transition(s) without exactly one reward') for p in problems)


def test_rewards_logged_out_of_order_still_match(cfg: dict) -> None:
    """
    A reward logged just before or after its state still belongs to it.

    Arrival order varies.
    """
    rng = np.random.default_rng(9)
    eps = _episodes(rng, [6])
    js, rew, ev = _streams(eps, [[EpisodeEvent.TRUNCATED]])
    jitter = np.array([-3, 2, -1, 4, -2, 1], np.int64) * (DT // 10)
    tr, problems = align(js, cfg, rewards=Stream(rew.times + jitter, rew.values), events=ev)
    assert problems == []
    assert np.array_equal(tr.rewards, eps[0]['r'])


def test_missing_end_event_marks_truncated(cfg: dict) -> None:
    rng = np.random.default_rng(7)
    eps = _episodes(rng, [3, 3])
    js, rew, ev = _streams(eps, [[EpisodeEvent.TERMINATED], [EpisodeEvent.TERMINATED]])
    keep = [i for i, v in enumerate(ev.values) if not (v[0] == 0 and v[1] != EpisodeEvent.START)]
    ev = Stream(ev.times[keep], [ev.values[i] for i in keep])
    tr, problems = align(js, cfg, rewards=rew, events=ev)
    assert tr.episodes.tolist() == [0, 0, 0, 1, 1, 1]
    assert tr.truncated.tolist() == [False, False, True, False, False, False]
    assert tr.terminated.tolist() == [False] * 5 + [True]
    assert any('without an end event' in p for p in problems)


def test_rewards_computed_when_no_reward_topic(cfg: dict) -> None:
    rng = np.random.default_rng(8)
    eps = _episodes(rng, [4])
    eps[0]['a'][0] = 5.0
    js, _, ev = _streams(eps, [[EpisodeEvent.TRUNCATED]])
    tr, problems = align(js, cfg, events=ev)
    th, om = eps[0]['s'][:-1, 0], eps[0]['s'][:-1, 1]
    u = np.clip(eps[0]['a'][:, 0], -2.0, 2.0)
    wrapped = np.arctan2(np.sin(th), np.cos(th))
    assert problems == []
    np.testing.assert_allclose(tr.rewards, -(wrapped**2 + 0.1 * om**2 + 0.001 * u**2), rtol=1e-12)


def test_commands_give_actions_when_no_effort(cfg: dict) -> None:
    rng = np.random.default_rng(9)
    eps = _episodes(rng, [4])
    js, rew, _ = _streams(eps, [[EpisodeEvent.TRUNCATED]])
    cmd = Stream(js.times[:-1] + 1, list(eps[0]['a']))
    bare = StateStream(js.stamps, js.times, js.states, [np.empty(0)] * len(js.times))
    tr, problems = align(bare, cfg, rewards=rew, commands=cmd)
    assert np.array_equal(tr.actions, eps[0]['a'])
    assert tr.truncated.tolist() == [False, False, False, True]
    assert any('actions taken from the last command' in p for p in problems)


def _bag_reward(**over):
    """Return the reward a bag without a reward topic gets under these overrides."""
    setup = load_setup(overrides=over)
    return make_system(setup).bag_reward(setup.topics.reward_function)


def test_reward_functions() -> None:
    s = np.array([[3 * np.pi, 1.0], [0.5, -2.0]])
    a = np.array([[-3.0], [0.1]])
    expected = -(
        np.array([np.pi, 0.5]) ** 2 + 0.1 * np.array([1.0, 4.0]) + 0.001 * np.array([4.0, 0.01])
    )
    np.testing.assert_allclose(_bag_reward()(s, a), expected, rtol=1e-12)
    np.testing.assert_allclose(
        _bag_reward(topics={'reward_function': 'pendulum'})(s, a), expected, rtol=1e-12
    )
    quadratic = _bag_reward(
        system={'Q': [1.0, 0.0, 0.0, 2.0], 'R': [3.0]}, topics={'reward_function': 'quadratic'}
    )
    np.testing.assert_allclose(quadratic(s[1:], a[1:]), [-(0.25 + 8.0 + 0.03)])
    x, u = np.array([[1.0, 2.0]]), np.array([[1.0, -1.0]])
    assert _bag_reward(system={'name': 'lqr'})(x, u)[0] == pytest.approx(-(0.4 + 0.8 * 4 + 2.0))
    with pytest.raises(ConfigError, match='reward_function'):
        _bag_reward(topics={'reward_function': 'nope'})
    with pytest.raises(ConfigError, match='quadratic reward needs'):
        _bag_reward(topics={'reward_function': 'quadratic'})  # the pendulum with the LQR's 2 x 2 R
    with pytest.raises(ConfigError, match='pendulum reward'):
        _bag_reward(
            system={'name': 'lqr', 'state_dim': 3, 'A': [0.0] * 9, 'B': [0.0] * 6, 'Q': [0.0] * 9},
            initial_state={'value': [0.0, 0.0, 0.0]},
            topics={'reward_function': 'pendulum'},
        )


def test_too_few_states(cfg: dict) -> None:
    js = StateStream(np.array([0]), np.array([0]), np.zeros((1, 2)), [np.empty(0)])
    tr, problems = align(js, cfg)
    assert len(tr) == 0 and problems


def test_effort_or_commands_decided_the_same_counted_a_slice_at_a_time(
        cfg: dict, monkeypatch: pytest.MonkeyPatch) -> None:
    """action_source auto counts the agreeing states in slices: any slice gives the same choice."""
    rng = np.random.default_rng(11)
    eps = _episodes(rng, [40, 30])
    js, rew, ev = _streams(eps, [[EpisodeEvent.TRUNCATED]] * 2)
    sent = [np.asarray(e, float) for e in js.efforts[1:]] + [np.zeros(1)]
    # a tenth of the states report another effort than the command: the effort stays the action
    for k in range(0, len(sent), 10):
        sent[k] = sent[k] + 0.5
    cmd = Stream(js.times + 1, list(sent))
    whole = align(js, cfg, rewards=rew, events=ev, commands=cmd)
    # a fifth of them: the commands take over
    for k in range(5, len(sent), 10):
        sent[k] = sent[k] + 0.5
    other = align(js, cfg, rewards=rew, events=ev, commands=Stream(cmd.times, sent))
    module = importlib.import_module('poem_ros.bags.align')  # not bags.align, the function
    for rows in (1, 7, 64):
        monkeypatch.setattr(module, '_AGREE_ROWS', rows)
        for before, commands in ((whole, cmd), (other, Stream(cmd.times, sent))):
            tr, problems = align(js, cfg, rewards=rew, events=ev, commands=commands)
            assert problems == before[1]
            assert all(np.array_equal(getattr(tr, c), getattr(before[0], c), equal_nan=True)
                       for c in ('states', 'actions', 'rewards', 'next_states', 'episodes'))
    assert not any('effort ignored' in p for p in whole[1])
    assert any('effort ignored' in p for p in other[1])


def test_rewards_match_in_order_at_epoch_nanoseconds(cfg: dict) -> None:
    """
    A reward logged 100 ns after the state before its own is still matched in order.

    Bag times are nanoseconds since 1970 (≈1.7e18): as floats those two times are one number.
    """
    rng = np.random.default_rng(12)
    eps = _episodes(rng, [6])
    js, rew, ev = _streams(eps, [[EpisodeEvent.TRUNCATED]])
    epoch = np.int64(1_700_000_000_123_456_789)
    states = StateStream(js.stamps + epoch, js.times + epoch, js.states, js.efforts)
    rt = rew.times + epoch
    rt[3] = states.times[3] + 100  # reward of reached state 4, logged right after state 3
    assert float(rt[3]) == float(states.times[3])
    tr, problems = align(states, cfg, rewards=Stream(rt, rew.values),
                         events=Stream(ev.times + epoch, ev.values))
    assert problems == []
    assert np.array_equal(tr.rewards, eps[0]['r'])
