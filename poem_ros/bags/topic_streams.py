"""
A topic's decoded columns (:mod:`poem_ros.bags.cdr_columns`) as the streams alignment reads.

What :class:`~poem_ros.bags.layout.JointMerger` makes of each JointState message, computed for a
whole batch at once where no message depends on the ones before it: every message names every
configured joint with all the state's fields (or is refused whatever came before: another
driver's joints, a joint named twice, a field of the wrong length). A batch holding a message that
does depend on them (a driver's partial JointState, a field left empty) goes through the merger
message by message, after the merger is told the last messages of the batches it skipped, so the
states are the same either way, bit for bit. Commands and the other topics are stacked the same
way.
"""

from __future__ import annotations

from typing import Any, TYPE_CHECKING

import numpy as np
from poem_ros.bags.cdr_columns import Ragged, TopicBatch
from poem_ros.bags.layout import JointMerger, OTHER_JOINTS
from poem_ros.bags.streams import (as_lengths, DEFECT, DefectCoder, LENGTH, Rows, StateStream,
                                   Stream)

if TYPE_CHECKING:
    from poem_ros.bags.layout import StateSpec

__all__ = ['StateBuilder', 'StreamBuilder']

FIELDS = ('position', 'velocity', 'effort')
MAX_ORDERS = 16
"""Distinct joint-name lists a bag's joint_states are counted by (more are not told apart)."""
MAX_ORDER_NAMES = 4096


def _take(rag: Ragged, rows: np.ndarray, cols: np.ndarray) -> np.ndarray:
    """Return elements ``cols`` of the arrays of ``rows``: (len(rows), len(cols))."""
    return rag.flat[rag.offsets[rows][:, None] + cols[None, :]]


def _put(out: np.ndarray, rag: Ragged, rows: np.ndarray, counts: np.ndarray) -> None:
    """Copy into ``out`` the arrays of ``rows`` whose length is its width (others stay NaN)."""
    width = out.shape[1]
    full = rows[counts[rows] == width]
    if full.size and width:
        out[full] = _take(rag, full, np.arange(width))


class _Table:
    """
    Fixed-width columns filled a batch at a time into arrays sized from the bag's index counts.

    Doubled when the counts lie, so reading holds each column once, never a list of batches.
    """

    def __init__(self, capacity: int, **columns: tuple[tuple[int, ...], Any]) -> None:
        """``columns``: name -> (the shape of a row, dtype)."""
        self.n = 0
        self._data = {name: np.empty((max(capacity, 1),) + shape, dtype)
                      for name, (shape, dtype) in columns.items()}

    def append(self, **blocks: np.ndarray) -> None:
        """Add the rows of a batch (one block per column, as many rows each)."""
        end = self.n + len(next(iter(blocks.values())))
        size = len(next(iter(self._data.values())))
        if end > size:
            for name, old in self._data.items():
                grown = np.empty((max(2 * size, end),) + old.shape[1:], old.dtype)
                grown[:self.n] = old[:self.n]
                self._data[name] = grown
        for name, block in blocks.items():
            self._data[name][self.n:end] = block
        self.n = end

    def __getitem__(self, name: str) -> np.ndarray:
        """Return a column's filled rows."""
        return self._data[name][:self.n]


class StateBuilder:
    """
    JointState batches -> the raw states, the efforts as actions, and what could not be mapped.

    ``orders`` counts the name lists of the state messages (at most :data:`MAX_ORDERS` kinds);
    ``in_bulk`` False takes every batch through the merger (the reference the tests compare with).
    """

    def __init__(self, spec: StateSpec, max_age_ns: int, name_lists: list[tuple[str, ...]],
                 orders: dict[tuple[str, ...], int], in_bulk: bool = True, capacity: int = 0
                 ) -> None:
        """Nothing read yet; ``name_lists`` is the decoder's (grows as it decodes)."""
        self.spec, self.merger, self.names = spec, JointMerger(spec, max_age_ns), name_lists
        self.orders, self.in_bulk, self.max_age_ns = orders, in_bulk, int(max_age_ns)
        self.rows = _Table(capacity, time=((), np.int64), stamp=((), np.int64),
                           state=((spec.state_dim,), np.float64),
                           effort=((spec.action_dim,), np.float64), effort_len=((), LENGTH),
                           defect=((), DEFECT))
        self.coder = DefectCoder()
        self.unmapped, self.first_unmapped, self.others = 0, '', 0
        self.other_names: set[str] = set()
        self._replay: dict[str, tuple[int, tuple]] = {}
        self._seen = 0
        self.batches = {'bulk': 0, 'merged': 0}
        """How many batches went each way."""
        self._index: dict[int, np.ndarray | str] = {}
        self._sizes: list[int] = []
        """How many names each name list holds (as far as lists are known)."""

    def _where(self, g: int) -> np.ndarray | str:
        """
        Return the message indices of the configured joints in name list g, in joint order.

        Or why a message of that list is no state, or 'partial' when it names only some.
        """
        if g not in self._index:
            where = self.merger._index(self.names[g])
            if isinstance(where, str):
                self._index[g] = where
            else:
                at, joint = where
                full = len(joint) == len(self.spec.joints)
                self._index[g] = at[np.argsort(joint)] if full else 'partial'
        return self._index[g]

    def add(self, batch: TopicBatch) -> None:
        """Take one batch, in bag order."""
        assert batch.names is not None and batch.stamps is not None
        ids, m = batch.names, len(batch.names)
        counts = {f: batch.arrays[f].counts for f in FIELDS}
        groups = np.unique(ids)
        where = {int(g): self._where(int(g)) for g in groups}
        self._sizes += [len(n) for n in self.names[len(self._sizes):]]
        size = np.array(self._sizes, np.int64)[ids]
        said = {g: w for g, w in where.items() if isinstance(w, str)}
        other = np.isin(ids, [g for g, w in said.items() if w == OTHER_JOINTS])
        refused = np.isin(ids, [g for g, w in said.items() if w not in (OTHER_JOINTS, 'partial')])
        complete = np.isin(ids, [g for g in where if g not in said])
        mismatch = np.zeros(m, bool)
        whole = np.ones(m, bool)
        for f in self.spec.fields:
            mismatch |= (counts[f] != 0) & (counts[f] != size)
            whole &= counts[f] == size
        mismatch &= ~other & ~refused
        per_joint = self.merger._per_joint
        effort_ok = (counts['effort'] == 0) | (counts['effort'] == size) | (not per_joint)
        simple = complete & whole & effort_ok & (self.max_age_ns >= 0)
        history = ~other & ~refused & ~mismatch & ~simple
        self._count_orders(ids[~other])
        if other.any():
            self.others += int(other.sum())
            for g in np.unique(ids[other]):
                self.other_names.update(self.names[g])
        merged = bool(history.any()) or not self.in_bulk
        self.batches['merged' if merged else 'bulk'] += 1
        if merged:
            self._merge(batch, other)
        else:
            self._bulk(batch, ids, size, counts, where, other, refused, mismatch, simple)
        self._seen += m

    def _count_orders(self, ids: np.ndarray) -> None:
        """Count the name lists of the state messages, in the order they first appear."""
        lists, first, n = np.unique(ids, return_index=True, return_counts=True)
        for k in np.argsort(first, kind='stable'):
            names = tuple(str(s)[:128] for s in self.names[lists[k]][:MAX_ORDER_NAMES])
            if names in self.orders or len(self.orders) < MAX_ORDERS:
                self.orders[names] = self.orders.get(names, 0) + int(n[k])

    def _row(self, batch: TopicBatch, i: int) -> tuple:
        """Return message i of a batch as the merger takes it."""
        assert batch.names is not None and batch.stamps is not None
        return (self.names[batch.names[i]], *(batch.arrays[f].row(i) for f in FIELDS),
                int(batch.stamps[i]))

    def _merge(self, batch: TopicBatch, other: np.ndarray) -> None:
        """Take a batch message by message through the merger (told the skipped ones first)."""
        for _, row in sorted(self._replay.values(), key=lambda kv: kv[0]):
            self.merger.update(*row)
        self._replay.clear()
        spec = self.spec
        keep = np.flatnonzero(~other)
        state = np.full((keep.size, spec.state_dim), np.nan)
        effort = np.full((keep.size, spec.action_dim), np.nan)
        effort_len = np.zeros(keep.size, np.int64)
        defect = np.zeros(keep.size, DEFECT)
        for j, i in enumerate(keep.tolist()):
            got, action, why = self.merger.update(*self._row(batch, i))
            effort_len[j] = action.size
            if action.size == spec.action_dim:
                effort[j] = action
            if got is None:
                defect[j] = self._unmapped(why)
                continue
            state[j] = got
        assert batch.stamps is not None
        self.rows.append(time=batch.times[keep], stamp=batch.stamps[keep], state=state,
                         effort=effort, effort_len=as_lengths(effort_len), defect=defect)

    def _unmapped(self, why: str) -> int:
        """Note a message that made no state; return the code of why."""
        self.unmapped, self.first_unmapped = self.unmapped + 1, self.first_unmapped or why
        return self.coder.code(why)

    def _bulk(self, batch: TopicBatch, ids: np.ndarray, size: np.ndarray,
              counts: dict[str, np.ndarray], where: dict[int, np.ndarray | str],
              other: np.ndarray, refused: np.ndarray, mismatch: np.ndarray,
              simple: np.ndarray) -> None:
        """Take a batch none of whose messages depends on the ones before it."""
        spec, m = self.spec, len(ids)
        state = np.full((m, spec.state_dim), np.nan)
        effort = np.full((m, spec.action_dim), np.nan)
        effort_len = counts['effort'].copy()
        per_joint = self.merger._per_joint
        mapped = simple & per_joint & (counts['effort'] > 0)
        for g, idx in where.items():
            if isinstance(idx, str):
                continue
            rows = np.flatnonzero(simple & (ids == g))
            n = len(spec.joints)
            for k, f in enumerate(spec.fields):
                state[rows, k * n:(k + 1) * n] = _take(batch.arrays[f], rows, idx)
            rows = np.flatnonzero(mapped & (ids == g))
            if rows.size:
                effort[rows] = _take(batch.arrays['effort'], rows, idx)
                effort_len[rows] = n
        _put(effort, batch.arrays['effort'], np.flatnonzero(~mapped), counts['effort'])
        why = np.full(m, '', object)
        for i in np.flatnonzero(refused):
            why[i] = where[int(ids[i])]
        for i in np.flatnonzero(mismatch):
            f = next(f for f in spec.fields if counts[f][i] not in (0, size[i]))
            why[i] = f'joint_states has {counts[f][i]} {f} value(s) for {size[i]} joint name(s)'
        keep = ~other
        reasons = why[keep]
        failed = np.flatnonzero(reasons != '')
        if failed.size:
            self.unmapped += int(failed.size)
            self.first_unmapped = self.first_unmapped or str(reasons[failed[0]])
        for key, pick in (('state', simple), ('effort', simple & (counts['effort'] == size))):
            rows = np.flatnonzero(pick)
            if rows.size:
                self._replay[key] = (self._seen + int(rows[-1]), self._row(batch, int(rows[-1])))
        assert batch.stamps is not None
        self.rows.append(time=batch.times[keep], stamp=batch.stamps[keep], state=state[keep],
                         effort=effort[keep], effort_len=as_lengths(effort_len[keep]),
                         defect=self.coder.codes(reasons))

    def result(self) -> tuple[StateStream, int, str, tuple[int, list[str]]]:
        """
        Return the stream and the merger's findings.

        (stream, messages lacking configured joints, why the first did, (messages of another
        driver's joints, their names)).
        """
        cols = self.rows
        stream = StateStream(stamps=cols['stamp'], times=cols['time'], states=cols['state'],
                             efforts=Rows(cols['effort'], cols['effort_len']),
                             defects=self.coder.defects(cols['defect']))
        return (stream, self.unmapped, self.first_unmapped,
                (self.others, sorted(self.other_names)))


class StreamBuilder:
    """Float64, MultiArray or JointTrajectory batches stacked ``width`` wide (NaN otherwise)."""

    def __init__(self, width: int, spec: StateSpec, name_lists: list[tuple[str, ...]],
                 trajectory: bool = False, capacity: int = 0) -> None:
        """Nothing read yet."""
        self.width, self.spec, self.names, self.trajectory = width, spec, name_lists, trajectory
        self.rows = _Table(capacity, time=((), np.int64), value=((width,), np.float64),
                           length=((), LENGTH))

    def add(self, batch: TopicBatch) -> None:
        """Take one batch, in bag order."""
        m = len(batch.times)
        value = np.full((m, self.width), np.nan)
        if self.trajectory:
            length = self._actions(batch, value)
        else:
            data = batch.arrays['data']
            length = data.counts
            if data.flat.dtype != np.float64:
                data = Ragged(data.flat.astype(np.float64), data.offsets)
            _put(value, data, np.arange(m), length)
        self.rows.append(time=batch.times, value=value, length=as_lengths(length))

    def _actions(self, batch: TopicBatch, value: np.ndarray) -> np.ndarray:
        """Fill the actions of JointTrajectory messages (:func:`trajectory_action`); lengths."""
        assert batch.names is not None
        spec, a = self.spec, batch.arrays
        points = a['points'].flat
        use_effort = a['effort'].counts > 0
        size = np.where(points > 0, np.where(use_effort, a['effort'].counts,
                                             a['positions'].counts), 0)
        length = size.copy()
        raw = np.ones(len(size), bool)
        if spec.action_dim == len(spec.joints):
            for g in np.unique(batch.names):
                names = self.names[g]
                rows = np.flatnonzero((batch.names == g) & (size == len(names)) & (size > 0))
                if not names or not rows.size:
                    continue
                raw[rows] = False
                at = {n: i for i, n in enumerate(names)}
                if not all(j in at for j in spec.joints):
                    length[rows] = 0
                    continue
                cols = np.array([at[j] for j in spec.joints], np.intp)
                length[rows] = cols.size
                for src, pick in ((a['effort'], use_effort), (a['positions'], ~use_effort)):
                    sub = rows[pick[rows]]
                    value[sub] = _take(src, sub, cols)
        for src, pick in ((a['effort'], use_effort), (a['positions'], ~use_effort)):
            _put(value, src, np.flatnonzero(raw & pick & (points > 0)), size)
        return length

    def result(self) -> Stream:
        """Return the stream of every batch taken."""
        return Stream(self.rows['time'], Rows(self.rows['value'], self.rows['length']))
