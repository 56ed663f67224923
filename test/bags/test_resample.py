"""
data.rate_hz: a fast, uneven log resampled to the policy's rate.

With the command in force and the rewards summed.
"""

from __future__ import annotations

import numpy as np
from poem_ros.bags.align import align, Rows, StateStream, Stream
from poem_ros.bags.resample import resample
from poem_ros.settings import load_setup
import pytest

LQR1 = {'name': 'lqr', 'action_dim': 1, 'B': [1.0, 0.0], 'R': [1.0]}
"""A 2-state, 1-action linear system: states and commands as the fast log below has them."""


def _fast_log(seed: int = 0):
    """
    States at 250 Hz (jittered bag times), a command every 20 ms, one reward per state.

    Two stretches 1 s apart.
    """
    rng = np.random.default_rng(seed)
    ms = 1_000_000
    t = np.r_[
        np.arange(0, 200 * ms, 4 * ms), np.arange(1200 * ms, 1400 * ms, 4 * ms)
    ] + rng.integers(0, 200_000, 100)
    x = np.c_[np.sin(t / 1e8), np.cos(t / 1e8)]
    states = StateStream(
        stamps=t,
        times=t,
        states=x,
        efforts=Rows(np.full((100, 1), np.nan), np.zeros(100, np.int64)),
    )
    ct = np.r_[np.arange(0, 200 * ms, 20 * ms), np.arange(1200 * ms, 1400 * ms, 20 * ms)] - 1 * ms
    commands = Stream(
        ct, Rows(np.arange(ct.size, dtype=np.float64)[:, None], np.ones(ct.size, np.int64))
    )
    rewards = Stream(t + 50_000, Rows(np.ones((100, 1)), np.ones(100, np.int64)))
    return states, commands, rewards


def test_a_250_hz_log_becomes_50_hz_transitions_with_the_command_in_force_and_summed_rewards() -> (
    None
):
    cfg = load_setup(
        overrides={'system': LQR1, 'data': {'rate_hz': 50.0}, 'topics': {'joint_max_age': 0.01}}
    )
    states, commands, rewards = _fast_log()
    tr, problems = align(states, cfg, rewards=rewards, commands=commands)
    assert (
        tr.num_episodes == 2 and len(tr) == 2 * 9
    )  # ticks every 20 ms over each 0.2 s stretch: 10 states, 9 steps
    assert np.allclose(tr.rewards, 5.0)  # five 250 Hz rewards per 50 Hz tick
    first = states.times[0]
    ticks = first + 20_000_000 * np.arange(9)
    held = (
        np.searchsorted(commands.times, ticks + 20_000_000, side='left') - 1
    )  # in force when the next tick is reached
    np.testing.assert_array_equal(tr.actions[:9, 0], commands.values.values[held, 0])
    assert not [p for p in problems if 'without exactly one reward' in p]


def test_ticks_without_a_fresh_state_are_unusable_and_counted() -> None:
    states, _, rewards = _fast_log()
    thinned = StateStream(
        stamps=states.stamps[::10],
        times=states.times[::10],
        states=states.states[::10],
        efforts=Rows(states.efforts.values[::10], states.efforts.lengths[::10]),
    )
    out, _, stale = resample(thinned, rewards, 50.0, max_age_ns=10_000_000, action_dim=1)
    assert stale == int((np.asarray(out.defects) != '').sum()) > 0
    assert out.times.size == 16 and np.all(
        np.diff(out.times[:8]) == 20_000_000
    )  # 8 ticks over each 0.16 s stretch
    t = thinned.times
    ages = [tick - t[t <= tick].max() for tick in out.times]
    assert (
        stale == sum(a > 10_000_000 for a in ages) >= 8
    )  # every other tick is 20 ms after a state, or more


def test_the_native_rate_changes_nothing() -> None:
    cfg = load_setup(overrides={'system': LQR1})
    states, commands, rewards = _fast_log()
    tr, _ = align(states, cfg, rewards=rewards, commands=commands)
    again, _ = align(
        states, cfg.override({'data': {'rate_hz': 0.0}}), rewards=rewards, commands=commands
    )
    np.testing.assert_array_equal(tr.states, again.states)
    with pytest.raises(Exception):
        load_setup(overrides={'data': {'rate_hz': -1.0}})
