"""
Where a run's data lies: the support of the fitted states, and a watch over states leaving it.

A learned model knows the system only where the data went; an actor served far from there acts on
guesses. A run keeps ``support.npz`` (:func:`write_support`, from every fitted state s and s′):

- a box: each axis' range over the fitted states, widened on each side by ``BOX_MARGIN`` of the
  range plus ``BOX_FLOOR`` (an axis that never moved still takes sensor noise); angle axes wrap,
  so their box is (-inf, inf);
- a seeded sample of ``SUPPORT_SAMPLE`` fitted states in features (each angle as its cos and sin,
  so ±π are neighbours), every feature scaled by the data's own mean and std;
- a radius: ``RADIUS_FACTOR`` × the ``RADIUS_QUANTILE`` quantile of the sample's leave-one-out
  nearest-neighbour distances (at least ``RADIUS_FLOOR``). A held-out fitted state is one more
  draw from the data, so its distance to the nearest sample state follows that same distribution,
  and three times its 99th percentile is rarely reached by the data itself but soon by a state in
  a region the data never visited.

A state is *outside* when it leaves the box or is farther than the radius from every sample state.
Measured on Pendulum-v1 random episodes (``generate(load_setup('config/pendulum.yaml'),
episodes=20, steps=100, seed=0)``: 2020 distinct fitted states): none of them is outside; of a
support sampling half of them, 0 % of the 1010 held out (the rule must stay at most 1 %); 0.4 %
(8 of 2000) of the states of fresh random episodes (seed 1); 100 % of those with their velocity
moved by three times the data's velocity range (off the box). The inverted double pendulum
(noisy-energy, same sizes): 0 % held out, 0 % fresh, 100 % with moved velocities, but states with
the two hinges swapped only 0.1 % (slider and hinge swapped: 0.2 %): near upright the joints share
their ranges, and 1513 states in 6 dimensions are too sparse for a distance rule to tell them
apart (a sharper radius flags fresh pendulum data too). Runs written before support.npz get a
coarser support from their gate_states.npz (:func:`support_of_run`). :class:`SupportWatch` turns
the outside flags of a state stream into a decision: too much of the last seconds outside.
Free of ROS: the policy server and offline deploy checks both use it.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TYPE_CHECKING

import numpy as np
from poem_ros.bounded_npz import read_npz
from poem_ros.errors import RunError
from poem_ros.learn.run_seal import gate_states_of
from poem_ros.learn.stamps import valid_gap
from scipy.spatial import cKDTree

if TYPE_CHECKING:
    from poem_ros.learn.run_seal import SealedRun

__all__ = ['SUPPORT_FILE', 'SUPPORT_SAMPLE', 'Support', 'build_support', 'write_support',
           'support_from_npz', 'support_of_run', 'SupportWatch']

SUPPORT_FILE = 'support.npz'
SUPPORT_SAMPLE = 2048
"""Fitted states a support keeps (a read support may hold up to four times as many)."""
BOX_MARGIN = 0.1
"""Each side of the box is widened by this share of the axis' range ..."""
BOX_FLOOR = 1e-3
"""... plus this much (rad, m or per second), so an axis that never moved is not a wall."""
RADIUS_QUANTILE = 0.99
RADIUS_FACTOR = 3.0
RADIUS_FLOOR = 1e-3
"""The smallest radius (in scaled features): a sample of repeated states has distances of 0."""
CHUNK = 1 << 20
"""Distances computed at once (states × sample states): 8 MB of float64 per chunk."""
MAX_STATE_DIM = 4096
"""The largest state a support is read for."""
_ARRAYS = {'low': np.float64, 'high': np.float64, 'sample': np.float64,
           'scale_mean': np.float64, 'scale_std': np.float64, 'radius': np.float64,
           'angles': np.int64}


def features(states: np.ndarray, angles: tuple[int, ...]) -> np.ndarray:
    """Return raw states (n, ds) in the support's coordinates, each angle as its cos and sin."""
    x = np.asarray(states, dtype=np.float64)
    cols = []
    for j in range(x.shape[1]):
        cols += [np.cos(x[:, j]), np.sin(x[:, j])] if j in angles else [x[:, j]]
    return np.stack(cols, axis=1)


def _loo_nearest(sample: np.ndarray) -> np.ndarray:
    """Return each sample row's distance to its nearest other row (leave one out)."""
    rows = max(1, CHUNK // max(1, len(sample)))
    norms = np.einsum('ij,ij->i', sample, sample)
    out = np.empty(len(sample))
    for i in range(0, len(sample), rows):
        p = sample[i:i + rows]
        d = norms[i:i + rows, None] + norms[None, :] - 2.0 * p @ sample.T
        d[np.arange(len(p)), np.arange(i, i + len(p))] = np.inf
        out[i:i + rows] = np.sqrt(np.maximum(d.min(axis=1), 0.0))
    return out


@dataclass(frozen=True, eq=False)
class Support:
    """
    The region the fitted states cover: a widened box and a sample with a radius around it.

    ``low``/``high`` (ds,): the box (angle axes -inf/inf); ``sample`` (m, f): fitted states in
    features, scaled by ``scale_mean``/``scale_std`` (f,); ``radius``: the nearest-neighbour
    distance in scaled features beyond which a state is outside; ``angles``: the angle axes.
    """

    low: np.ndarray
    high: np.ndarray
    sample: np.ndarray
    scale_mean: np.ndarray
    scale_std: np.ndarray
    radius: float
    angles: tuple[int, ...]
    _tree: cKDTree = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        """Index the sample (a k-d tree: a state's nearest sample in microseconds, per command)."""
        object.__setattr__(self, '_tree', cKDTree(self.sample))

    def _parts(self, states: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Return per state whether it is below the box, above it (n, ds), and far (n,)."""
        x = np.asarray(states, dtype=np.float64).reshape(-1, len(self.low))
        below, above = ~(x >= self.low), ~(x <= self.high)
        with np.errstate(invalid='ignore'):  # cos and sin of an infinite angle: NaN, outside
            z = (features(x, self.angles) - self.scale_mean) / self.scale_std
        bad = ~np.all(np.isfinite(z), axis=1)
        z[bad] = 0.0
        near, _ = self._tree.query(z, k=1, distance_upper_bound=self.radius * (1 + 1e-12))
        return below, above, bad | ~(near <= self.radius)

    def outside(self, states: np.ndarray) -> np.ndarray:
        """Return per state (n,) whether it is outside: off the box or far from every sample."""
        below, above, far = self._parts(states)
        return below.any(axis=1) | above.any(axis=1) | far

    def report(self, states: np.ndarray, names: Sequence[str]) -> dict[str, Any]:
        """
        Return how much of ``states`` lies outside, and along which axes (``names``: one each).

        ``axes``: the axes some state leaves the box on, worst first, each with the shares below
        and above it, the box (``data_low``/``data_high``: the fitted range widened by the
        margin) and the states' own range (``seen_*``); ``far``: the share outside by distance
        alone, inside the box.
        """
        x = np.asarray(states, dtype=np.float64).reshape(-1, len(self.low))
        if len(names) != x.shape[1]:
            raise ValueError(f'{len(names)} axis name(s) for states of {x.shape[1]}')
        n = len(x)
        if not n:
            return {'states': 0, 'outside': 0, 'share': 0.0, 'axes': [], 'far': 0.0}
        below, above, far = self._parts(x)
        off = below.any(axis=1) | above.any(axis=1)
        share_below, share_above = below.mean(axis=0), above.mean(axis=0)
        order = np.argsort(-(share_below + share_above), kind='stable')
        axes = [{
            'name': str(names[j]),
            'below': float(share_below[j]),
            'above': float(share_above[j]),
            'data_low': float(self.low[j]),
            'data_high': float(self.high[j]),
            'seen_low': float(np.nanmin(x[:, j])),
            'seen_high': float(np.nanmax(x[:, j])),
        } for j in order if share_below[j] + share_above[j] > 0]
        count = int(np.count_nonzero(off | far))
        return {
            'states': n,
            'outside': count,
            'share': count / n,
            'axes': axes,
            'far': float(np.count_nonzero(far & ~off) / n),
        }


def build_support(states: np.ndarray, next_states: np.ndarray, angles: tuple[int, ...],
                  seed: int, size: int = SUPPORT_SAMPLE) -> Support:
    """
    Return the support of the fitted states s and s′ (a seeded sample of ``size`` of them).

    Each distinct state counts once (s′ of one step is s of the next), so the sample holds distinct
    states and its nearest-neighbour distances measure how densely the data covers its region.
    """
    x = np.concatenate([np.asarray(states, dtype=np.float64),
                        np.asarray(next_states, dtype=np.float64)]).reshape(
        -1, np.asarray(states).shape[-1])
    if not len(x) or not np.all(np.isfinite(x)):
        raise ValueError('a support needs at least one state, every entry finite')
    x = np.unique(x, axis=0)
    angles = tuple(sorted(int(a) for a in angles))
    lo, hi = x.min(axis=0), x.max(axis=0)
    pad = BOX_MARGIN * (hi - lo) + BOX_FLOOR
    wraps = np.isin(np.arange(x.shape[1]), angles)
    low = np.where(wraps, -np.inf, lo - pad)
    high = np.where(wraps, np.inf, hi + pad)
    f = features(x, angles)
    mean, std = f.mean(axis=0), f.std(axis=0)
    widest = float(std.max())
    std = np.where(std > max(1e-12, 1e-6 * widest), std, 1.0)
    rng = np.random.default_rng(seed)
    pick = np.sort(rng.choice(len(x), size=min(size, len(x)), replace=False))
    sample = (f[pick] - mean) / std
    loo = _loo_nearest(sample) if len(sample) > 1 else np.zeros(1)
    radius = max(RADIUS_FACTOR * float(np.quantile(loo, RADIUS_QUANTILE)), RADIUS_FLOOR)
    return Support(low, high, sample, mean, std, radius, angles)


def write_support(run: Path, states: np.ndarray, next_states: np.ndarray,
                  angles: tuple[int, ...], seed: int) -> None:
    """
    Write the support of a run's fitted states (s and s′) to ``run``/support.npz.

    ``angles``: the system's angle axes (``make_system(setup).angles``); ``seed`` picks the sample
    (the fit's seed: the same data give the same file). About 50 kB for a pendulum.
    """
    s = build_support(states, next_states, angles, seed)
    np.savez(Path(run) / SUPPORT_FILE, low=s.low, high=s.high, sample=s.sample,
             scale_mean=s.scale_mean, scale_std=s.scale_std,
             radius=np.float64(s.radius), angles=np.asarray(s.angles, dtype=np.int64))


def support_from_npz(data: bytes, state_dim: int, where: str) -> Support:
    """Return the support in an .npz's bytes, validated whole; a RunError naming ``where``."""
    if not 0 < state_dim <= MAX_STATE_DIM:
        raise RunError(f'{where}: a state of {state_dim} entries has no support')
    a = read_npz(data, where, _ARRAYS, 4 * SUPPORT_SAMPLE * 2 * state_dim)
    angles = tuple(int(i) for i in a['angles'].reshape(-1))
    f = state_dim + len(angles)
    wraps = np.isin(np.arange(state_dim), angles)
    low, high, sample = a['low'], a['high'], a['sample']
    ok = (
        a['angles'].ndim == 1 and list(angles) == sorted(set(angles))
        and all(0 <= i < state_dim for i in angles)
        and low.shape == high.shape == (state_dim,)
        and np.all(np.where(wraps, (low == -np.inf) & (high == np.inf),
                            np.isfinite(low) & np.isfinite(high) & (low < high)))
        and sample.ndim == 2 and sample.shape[1] == f and 0 < len(sample) <= 4 * SUPPORT_SAMPLE
        and bool(np.all(np.isfinite(sample)))
        and a['scale_mean'].shape == a['scale_std'].shape == (f,)
        and bool(np.all(np.isfinite(a['scale_mean'])))
        and bool(np.all(np.isfinite(a['scale_std']) & (a['scale_std'] > 0)))
        and a['radius'].shape == () and bool(np.isfinite(a['radius'])) and a['radius'] > 0
    )
    if not ok:
        raise RunError(
            f'{where} is not the support of states of {state_dim}: a box of {state_dim} (angle'
            f' axes infinite, the rest finite and low < high), up to {4 * SUPPORT_SAMPLE} finite'
            f' sample rows of {state_dim} + angles features, a finite positive scale and radius'
        )
    return Support(low.copy(), high.copy(), np.ascontiguousarray(sample),
                   a['scale_mean'].copy(), a['scale_std'].copy(), float(a['radius']), angles)


def support_of_run(sealed: SealedRun, state_dim: int,
                   angles: tuple[int, ...]) -> Support | None:
    """
    Return a run's support: its support.npz, else one built from its gate_states.npz, else None.

    The fallback (runs written before support.npz) is coarser: 256 logged transitions instead of
    every fitted state, so its box is narrower and its radius wider. A support.npz whose angles
    are not the system's is refused (RunError).
    """
    raw = sealed.data.get(SUPPORT_FILE)
    if raw is not None:
        where = str(sealed.run / SUPPORT_FILE)
        support = support_from_npz(raw, state_dim, where)
        if support.angles != tuple(sorted(angles)):
            raise RunError(f'{where} treats axes {list(support.angles)} as angles, the system'
                           f' {sorted(angles)}')
        return support
    gate = gate_states_of(sealed, state_dim)
    if gate is None:
        return None
    return build_support(gate[0], gate[1], angles, seed=0)


class SupportWatch:
    """
    The share of recent states outside the support, over a time window.

    The window holds the states of the last ``window_s`` seconds, ``(t - window_s, t]``, on the
    watch's own clock, which advances only by the valid gaps between consecutive stamps
    (:func:`~poem_ros.learn.stamps.valid_gap`: a repeated stamp or one going back adds no time and
    never restarts the watch, so a driver's faulty clock cannot keep it from covering). It has
    *covered* the window once the first state since (re)start is at least ``window_s`` old;
    :meth:`update` says True from then on while strictly more than ``max_share`` of the window's
    states are outside. A gap longer than ``window_s`` restarts the watch.
    """

    def __init__(self, window_s: float, max_share: float) -> None:
        """Watch ``window_s`` seconds (0: never alarm) against the share ``max_share``."""
        if not (np.isfinite(window_s) and window_s >= 0 and 0 <= max_share <= 1):
            raise ValueError(f'a window of {window_s!r} s and a share of {max_share!r}: need'
                             ' a finite window ≥ 0 and a share within [0, 1]')
        self.window_s, self.max_share = float(window_s), float(max_share)
        self._states: deque[tuple[float, bool]] = deque()
        self._outside = 0
        self._first: float | None = None
        self._stamp: float | None = None
        self._clock = 0.0

    def reset(self) -> None:
        """Forget every state (on activate, a new actor)."""
        self._states.clear()
        self._outside, self._first, self._stamp, self._clock = 0, None, None, 0.0

    @property
    def share(self) -> float:
        """Return the share of the window's states that are outside (0 with none)."""
        return self._outside / len(self._states) if self._states else 0.0

    def update(self, t: float, outside: bool) -> bool:
        """Add the state at time ``t`` (s); return whether too much of the window is outside."""
        if self.window_s <= 0:
            return False
        gap = valid_gap(self._stamp, t)
        if gap is not None and gap > self.window_s:
            self.reset()
            gap = None
        self._stamp, self._clock = float(t), self._clock + (gap or 0.0)
        t = self._clock
        if self._first is None:
            self._first = t
        self._states.append((t, bool(outside)))
        self._outside += bool(outside)
        while self._states[0][0] <= t - self.window_s:
            self._outside -= self._states.popleft()[1]
        covered = t - self._first >= self.window_s
        return covered and self.share > self.max_share
