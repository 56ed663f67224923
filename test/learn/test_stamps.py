"""Stamps as evidence: repeats and steps back counted, and no time taken from them."""

from __future__ import annotations

import numpy as np
from poem_ros.learn.stamps import describe_faults, stamp_faults, StampWatch, valid_gap
from poem_ros.learn.support import SupportWatch

SECOND = 1_000_000_000


def test_a_watch_counts_repeats_and_steps_back_and_not_missing_stamps() -> None:
    watch = StampWatch()
    said = [watch.update(t) for t in (1 * SECOND, 2 * SECOND, 2 * SECOND, SECOND, 0, 3 * SECOND)]
    assert said[0] is None and said[1] is None and said[4] is None and said[5] is None
    assert 'repeats' in said[2] and 'before the one before' in said[3]
    assert (watch.duplicates, watch.backwards, watch.faults) == (1, 1, 2)
    assert valid_gap(2.0, 2.0) == 0.0 and valid_gap(2.0, 1.0) == 0.0
    assert valid_gap(1.0, 1.5) == 0.5 and valid_gap(None, 1.0) is None


def test_a_bags_faults_are_one_line() -> None:
    t = np.arange(10) * SECOND
    assert describe_faults(stamp_faults(t)) is None
    line = describe_faults(stamp_faults(np.repeat(t, 2)))
    assert line == 'stamps are not a clock: 10 repeat the one before and 0 go back, of 20 states'


def _fires(stamps: np.ndarray) -> int:
    """Return how many states of an all-outside stream find the 1 s window over its share."""
    watch = SupportWatch(1.0, 0.5)
    return sum(watch.update(t / SECOND, True) for t in stamps)


def test_the_support_cut_off_fires_on_duplicated_and_jumping_stamps() -> None:
    """Before: a stamp going back restarted the window, so 0 of 400 such states ever fired."""
    t = np.arange(400, dtype=np.int64) * (SECOND // 20)
    assert _fires(t) > 300
    assert _fires(np.repeat(t[:200], 2)) > 300  # every state twice with one stamp
    assert _fires(t - (np.arange(400) // 20) * SECOND) > 300  # back 1 s every 20 states
    assert _fires(np.zeros(400, np.int64) + SECOND) == 0  # no time passes: never covers
