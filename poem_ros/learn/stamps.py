"""
State stamps as evidence: a stamp that repeats or goes back says nothing about elapsed time.

The policy server's rate limit and its data-support window, and ``poem deploy-check``'s rate
check, read time from the states' header stamps. A driver that stamps two states alike, or whose
clock jumps back, would otherwise re-open the rate limit by a full period per duplicate, restart
the support window on every jump (so it never covers), or pass the rate check on the median of
sorted gaps. Here a stamp is *valid* when it is later than the one before it in arrival order;
only the gaps between consecutive valid stamps count as time (:func:`valid_gap`), and each
duplicate or step back is counted (:class:`StampWatch` streaming, :func:`stamp_faults` on a
bag). ROS-free.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ['valid_gap', 'StampWatch', 'stamp_faults', 'describe_faults']


def valid_gap(previous: float | None, t: float | None) -> float | None:
    """
    Return the time from ``previous`` to ``t`` (s) if it is evidence of elapsed time.

    0.0 for a repeat or a step back (no time passed that the stamps can show), None where either
    stamp is unknown.
    """
    if previous is None or t is None:
        return None
    gap = float(t) - float(previous)
    return gap if gap > 0.0 else 0.0


@dataclass
class StampWatch:
    """The stamps of a state stream in arrival order: duplicates and steps back counted."""

    duplicates: int = 0
    backwards: int = 0
    _last: int | None = None

    @property
    def faults(self) -> int:
        """Return the stamps that repeated or went back so far."""
        return self.duplicates + self.backwards

    def update(self, stamp_ns: int) -> str | None:
        """Take the next state's stamp (ns; 0: none); return what is wrong with it, or None."""
        if not stamp_ns:
            return None
        last, self._last = self._last, int(stamp_ns)
        if last is None or stamp_ns > last:
            return None
        if stamp_ns == last:
            self.duplicates += 1
            return f'{stamp_ns} ns repeats the one before'
        self.backwards += 1
        return f'{stamp_ns} ns lies {(last - stamp_ns) / 1e9:.3g} s before the one before'


def stamp_faults(times_ns: np.ndarray) -> dict[str, int]:
    """Return the duplicates and steps back among ``times_ns`` in arrival order, and the count."""
    gaps = np.diff(np.asarray(times_ns, dtype=np.int64))
    return {'states': int(len(times_ns)), 'duplicates': int(np.count_nonzero(gaps == 0)),
            'backwards': int(np.count_nonzero(gaps < 0))}


def describe_faults(faults: dict[str, int]) -> str | None:
    """Return one line naming a stream's faulty stamps, or None when every stamp is later."""
    if not faults['duplicates'] and not faults['backwards']:
        return None
    return (f"stamps are not a clock: {faults['duplicates']} repeat the one before and"
            f" {faults['backwards']} go back, of {faults['states']} states")
