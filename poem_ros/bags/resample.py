"""
A log at the rate the policy acts.

States at ticks of ``1/data.rate_hz``, rewards summed over each tick.

Drivers publish states faster than a policy should act (a 500 Hz joint_state_broadcaster, a 50 Hz
controller), and at uneven times. Resampling makes the transitions the policy will see: within each
stretch of the log (a gap longer than three ticks ends one, so episodes stay apart) a tick every
``1/rate_hz`` seconds of bag time, the state at a tick the latest usable one at or before it, the
reward of a tick the sum of the rewards logged since the previous tick (each reward belongs to the
state it reached and may be logged just before or after it, so the windows lead the ticks by half a
logged state period). The command in force at a tick is what alignment's zero-order hold picks.
"""

from __future__ import annotations

import numpy as np
from poem_ros.bags.streams import (DEFECT, defect_codes, Defects, LENGTH, Rows, stack_rows,
                                   StateStream, Stream)

__all__ = ['resample']


def _ticks(times: np.ndarray, period: int) -> tuple[np.ndarray, np.ndarray]:
    """
    Return tick times every ``period`` ns within each stretch of sorted ``times``.

    A gap over three periods starts a new stretch; also which ticks open a stretch.
    """
    starts = np.flatnonzero(np.r_[True, np.diff(times) > 3 * period])
    ends = np.r_[starts[1:], times.size] - 1
    counts = (times[ends] - times[starts]) // period + 1
    firsts = np.cumsum(counts) - counts
    offsets = np.arange(int(counts.sum())) - np.repeat(firsts, counts)
    opening = np.zeros(offsets.size, dtype=bool)
    opening[firsts] = True
    return np.repeat(times[starts], counts) + offsets * period, opening


def _summed(rewards: Stream, ticks: np.ndarray, opening: np.ndarray, lead: int) -> Stream:
    """
    One reward per tick that does not open a stretch.

    The sum of the rewards logged in (previous tick, tick], the window moved ``lead`` ns later,
    stamped at the tick; NaN where the window holds a malformed reward, none where it holds no
    reward at all (alignment drops and counts those transitions).
    """
    order = np.argsort(np.asarray(rewards.times, np.int64), kind='stable')
    rt = np.asarray(rewards.times, np.int64)[order]
    values, lengths = stack_rows(rewards.values, order, 1)
    bad = (lengths != 1) | ~np.isfinite(values[:, 0])
    total = np.r_[0.0, np.cumsum(np.where(bad, 0.0, values[:, 0]))]
    broken = np.r_[0, np.cumsum(bad)]
    at = np.searchsorted(rt, ticks + lead, side='right')
    sums = np.where(broken[at[1:]] > broken[at[:-1]], np.nan, total[at[1:]] - total[at[:-1]])
    keep = np.flatnonzero((at[1:] > at[:-1]) & ~opening[1:])
    return Stream(ticks[1:][keep], Rows(sums[keep, None], np.ones(keep.size, dtype=LENGTH)))


def resample(states: StateStream, rewards: Stream | None, rate_hz: float, max_age_ns: int,
             action_dim: int) -> tuple[StateStream, Stream | None, int]:
    """
    Return the states at ticks of ``1/rate_hz`` and the rewards summed per tick.

    States are stamped with the tick; also how many ticks found no usable state within
    ``max_age_ns`` before them (unusable rows, so alignment drops and counts the transitions around
    them).
    """
    period = int(round(1e9 / rate_hz))
    order = np.argsort(np.asarray(states.times, np.int64), kind='stable')
    times = np.asarray(states.times, np.int64)[order]
    x = np.asarray(states.states, np.float64)[order]
    keep = (defect_codes(states.defects, times.size)[0][order] == 0) & np.isfinite(x).all(axis=1)
    if np.count_nonzero(keep) < 2:
        return states, rewards, 0
    times, x = times[keep], x[keep]
    efforts, lengths = stack_rows(states.efforts, order[keep], action_dim)
    ticks, opening = _ticks(times, period)
    at = np.searchsorted(times, ticks, side='right') - 1
    stale = ticks - times[at] > max_age_ns
    why = Defects(stale.astype(DEFECT),
                  ('', 'no state within topics.joint_max_age before a data.rate_hz tick'))
    out = StateStream(
        stamps=ticks,
        times=ticks,
        states=x[at],
        efforts=Rows(efforts[at], lengths[at]),
        defects=why,
    )
    lead = int(np.median(np.diff(times))) // 2
    return (
        out,
        (None if rewards is None else _summed(rewards, ticks, opening, lead)),
        int(stale.sum()),
    )
