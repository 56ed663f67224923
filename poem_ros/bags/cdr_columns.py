"""
A topic's CDR messages decoded in bulk into numpy columns, the same values rosbags decodes.

The raw messages of one batch are packed into one buffer, each starting at a multiple of 8, so
every 4-byte field (its offset aligned to 4 from the end of the 4-byte encapsulation header) and
every 8-byte one is an element of a ``uint32`` or ``uint64`` view of that buffer. The walk then
goes field by field over all messages at once, the way rosbags' generated deserialiser goes over
one: strings are a uint32 length (counting the NUL), the bytes and the NUL; sequences a uint32
count and the elements, 8-byte elements aligned to 8 only when there is one; every length is
checked against the bytes the message holds before anything is read. A message the walk does not
take (short, another encapsulation, a bad length, a string that is not UTF-8, more than
:data:`MAX_ITEMS` strings, dimensions or points, trailing bytes rosbags refuses) is handed to
rosbags' deserialiser instead, as is every message of a topic whose definition in the bag is not
the ROS 2 Jazzy one: what it raises is what the reader raised before.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

__all__ = ['FAST_TYPES', 'MAX_ITEMS', 'Ragged', 'TopicBatch', 'TopicDecoder', 'same_definition']

JOINT_STATE = 'sensor_msgs/msg/JointState'
FLOAT64 = 'std_msgs/msg/Float64'
F64_ARRAY = 'std_msgs/msg/Float64MultiArray'
I64_ARRAY = 'std_msgs/msg/Int64MultiArray'
TRAJECTORY = 'trajectory_msgs/msg/JointTrajectory'
FAST_TYPES = (JOINT_STATE, FLOAT64, F64_ARRAY, I64_ARRAY, TRAJECTORY)
"""The message types walked in bulk; any other goes through rosbags message by message."""
MAX_ITEMS = 1024
"""Strings, dimensions or trajectory points of one message the walk takes (more: rosbags)."""
_PADS = tuple(bytes(k) for k in range(8))


@dataclass(frozen=True)
class Ragged:
    """One array per message: all of them end to end (``flat``) and where each starts."""

    flat: np.ndarray
    offsets: np.ndarray

    @property
    def counts(self) -> np.ndarray:
        """Return each message's length."""
        return np.diff(self.offsets)

    def row(self, i: int) -> np.ndarray:
        """Return message i's array."""
        return self.flat[self.offsets[i]:self.offsets[i + 1]]


@dataclass
class TopicBatch:
    """
    A batch of one topic's messages as columns.

    ``times`` are the bag times; ``stamps`` the header stamps in ns (JointState); ``names`` an
    index into the decoder's ``name_lists`` (JointState's ``name``, JointTrajectory's
    ``joint_names``); ``arrays`` the numeric fields: ``position``, ``velocity``, ``effort``
    (JointState), ``data`` (Float64 as one value per message, the MultiArrays), ``points`` (how
    many a JointTrajectory has), ``positions`` and ``effort`` (its first point's, empty without
    one).
    """

    times: np.ndarray
    stamps: np.ndarray | None = None
    names: np.ndarray | None = None
    arrays: dict[str, Ragged] = field(default_factory=dict)
    slow: int = 0
    """How many of the batch's messages went through rosbags."""


class _Packed:
    """Raw messages end to end, each padded to a multiple of 8 bytes, with uint32/uint64 views."""

    def __init__(self, raws: Sequence[bytes]) -> None:
        """Pack ``raws``."""
        m = len(raws)
        self.sizes = np.fromiter(map(len, raws), np.int64, count=m)
        pad = -self.sizes % 8
        parts: list[Any] = [b''] * (2 * m)
        parts[0::2] = raws
        parts[1::2] = [_PADS[p] for p in pad.tolist()]
        blob = b''.join(parts) + bytes(16)
        self.starts = np.zeros(m, np.int64)
        np.cumsum((self.sizes + pad)[:-1], out=self.starts[1:])
        self.buf = np.frombuffer(blob, np.uint8)
        self.u32 = np.frombuffer(blob, '<u4')
        self.u64 = np.frombuffer(blob, '<u8', offset=4, count=(len(blob) - 4) // 8)


class _Walk:
    """
    A cursor per message, moved field by field over all messages of a batch at once.

    ``ok`` is False for a message once anything about it is not what rosbags would decode the
    same way; its reads are then skipped (and it goes to rosbags).
    """

    def __init__(self, packed: _Packed) -> None:
        """Check the encapsulation header; cursors at the first field."""
        self.p = packed
        m = len(packed.sizes)
        self.pos = np.zeros(m, np.int64)
        self.end = packed.sizes - 4
        head = packed.buf[packed.starts[:, None] + np.arange(2)] if m else np.zeros((0, 2))
        self.ok = (packed.sizes >= 4) & (head[:, 0] == 0) & (head[:, 1] <= 1)
        self.little = head[:, 1] == 1
        self.texts: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = []
        """Strings walked whose bytes nobody decodes: checked to be UTF-8 at the end."""

    def _live(self, where: np.ndarray | None) -> np.ndarray:
        return self.ok if where is None else self.ok & where

    def _align(self, live: np.ndarray, size: int) -> None:
        self.pos = np.where(live, (self.pos + size - 1) & -size, self.pos)

    def _fits(self, live: np.ndarray, nbytes: np.ndarray | int) -> np.ndarray:
        """Return the live messages that hold ``nbytes`` more from their cursor; drop the rest."""
        good = live & (self.pos + nbytes <= self.end)
        self.ok &= good | ~live
        return good

    def _word(self, size: int, where: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
        """Read an aligned 4- or 8-byte field, native order; (value or 0, read)."""
        live = self._live(where)
        self._align(live, size)
        good = self._fits(live, size)
        at = self.p.starts + 4 + self.pos
        if size == 4:
            v = self.p.u32[np.where(good, at >> 2, 0)]
        else:
            v = self.p.u64[np.where(good, (at - 4) >> 3, 0)]
        v = np.where(self.little, v, v.byteswap())
        v[~good] = 0
        self.pos = np.where(good, self.pos + size, self.pos)
        return v, good

    def u32(self, where: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Read a uint32 (as int64)."""
        v, good = self._word(4, where)
        return v.astype(np.int64), good

    def i32(self, where: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Read an int32 (as int64)."""
        v, good = self._word(4, where)
        return v.view(np.int32).astype(np.int64), good

    def u64(self, where: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Read an 8-byte field as its bits (uint64, native order)."""
        return self._word(8, where)

    def string(
        self, where: np.ndarray | None = None, decoded: bool = False
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """
        Walk a string: (where its bytes start in the buffer, their count without NUL, read).

        Unless the caller decodes it (``decoded``), it is checked to be UTF-8 by :meth:`finish`.
        """
        length, good = self.u32(where)
        good = self._fits(good, length)
        empty = good & (length < 1)
        last = self.p.buf[np.where(good & ~empty, self.p.starts + 3 + self.pos + length, 0)]
        bad = empty | (good & (last != 0))
        self.ok &= ~bad
        good &= ~bad
        start = self.p.starts + 4 + self.pos
        self.pos = np.where(good, self.pos + length, self.pos)
        length = np.where(good, length - 1, 0)
        if not decoded:
            self.texts.append((start, length, good))
        return start, length, good

    def count(self, minimum: int, cap: int, where: np.ndarray | None = None
              ) -> tuple[np.ndarray, np.ndarray]:
        """Read a sequence's count, refused past what the bytes left could hold or ``cap``."""
        n, good = self.u32(where)
        fits = self._fits(good, n * minimum) & (n <= cap)
        self.ok &= fits | ~good
        return np.where(fits, n, 0), fits

    def numbers(
        self, where: np.ndarray | None = None
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Walk a sequence of 8-byte numbers: (its first element in the uint64 view, count, ok)."""
        n, good = self.count(8, 1 << 32, where)
        self._align(good & (n > 0), 8)
        good = self._fits(good, 8 * n)
        first = (self.p.starts + self.pos) >> 3
        self.pos = np.where(good, self.pos + 8 * n, self.pos)
        return first, np.where(good, n, 0), good

    def strings(self, where: np.ndarray | None = None
                ) -> tuple[np.ndarray, list[tuple[np.ndarray, np.ndarray]]]:
        """Walk a sequence of strings: (count, per position k: (bytes start, length))."""
        n, good = self.count(5, MAX_ITEMS, where)
        items = []
        for k in range(int(n[good].max(initial=0))):
            start, length, _ = self.string(good & (n > k), decoded=True)
            items.append((start, length))
        return n, items

    def finish(self) -> np.ndarray:
        """
        Return the messages read whole (rosbags refuses more than 3 bytes left over).

        And whose strings are UTF-8: all ASCII, or decoded one distinct string at a time.
        """
        self.ok &= self.pos + 3 >= self.end
        for start, length, good in self.texts:
            rows = np.flatnonzero(good & self.ok & (length > 0))
            if not rows.size:
                continue
            n = length[rows]
            off = np.zeros(rows.size, np.int64)
            np.cumsum(n[:-1], out=off[1:])
            high = self.p.buf[np.repeat(start[rows] - off, n) + np.arange(int(n.sum()))] >= 0x80
            wide = rows[np.add.reduceat(high, off) > 0]
            seen: dict[bytes, bool] = {}
            for i in wide.tolist():
                text = bytes(self.p.buf[start[i]:start[i] + length[i]])
                if text not in seen:
                    try:
                        text.decode()
                        seen[text] = True
                    except UnicodeDecodeError:
                        seen[text] = False
                self.ok[i] &= seen[text]
        return self.ok


def _gather(packed: _Packed, little: np.ndarray, first: np.ndarray, counts: np.ndarray
            ) -> np.ndarray:
    """Return the 8-byte elements of every message's sequence end to end, as native uint64."""
    total = int(counts.sum())
    if not total:
        return np.zeros(0, np.uint64)
    off = np.zeros(len(counts), np.int64)
    np.cumsum(counts[:-1], out=off[1:])
    idx = np.repeat(first - off, counts) + np.arange(total)
    v = packed.u64[idx]
    return np.where(np.repeat(little, counts), v, v.byteswap())


def _assemble(packed: _Packed, walk: _Walk, seq: tuple[np.ndarray, np.ndarray, np.ndarray],
              slow: dict[int, np.ndarray], dtype: Any) -> Ragged:
    """
    Return one sequence field of every message as a Ragged of ``dtype`` (float64 or int64).

    The walked messages' elements come from the buffer (their bits unchanged), the others'
    (``slow``: row -> the array rosbags decoded) from there.
    """
    first, counts, _ = seq
    counts = np.where(walk.ok, counts, 0)
    for i, arr in slow.items():
        counts[i] = np.size(arr)
    offsets = np.zeros(len(counts) + 1, np.int64)
    np.cumsum(counts, out=offsets[1:])
    fast = np.where(walk.ok, counts, 0)
    bits = _gather(packed, walk.little[walk.ok], first[walk.ok], fast[walk.ok])
    flat = np.empty(int(offsets[-1]), dtype)
    if bits.size:
        rows = np.flatnonzero(walk.ok)
        dest = np.repeat(offsets[rows] - np.concatenate([[0], np.cumsum(fast[rows])[:-1]]),
                         fast[rows]) + np.arange(bits.size)
        flat[dest] = bits.view(dtype)
    for i, arr in slow.items():
        flat[offsets[i]:offsets[i + 1]] = np.asarray(arr, dtype).reshape(-1)
    return Ragged(flat, offsets)


def same_definition(bag_store: Any, ours: Any, msgtype: str) -> bool:
    """Whether a bag defines ``msgtype`` and every type it nests exactly as ROS 2 Jazzy does."""
    todo, seen = [msgtype], set()
    while todo:
        name = todo.pop()
        if name in seen:
            continue
        seen.add(name)
        theirs, mine = bag_store.fielddefs.get(name), ours.fielddefs.get(name)
        if mine is None or theirs != mine:
            return False
        for _, desc in mine[1]:
            inner = desc[1][0] if desc[0] in (3, 4) else desc
            if inner[0] == 2:
                todo.append(inner[1])
    return True


class TopicDecoder:
    """
    Decode batches of one topic's raw messages into :class:`TopicBatch` columns.

    ``deserialize`` (raw bytes -> message object) is rosbags' and decodes what the walk does not
    take; ``fast`` False sends every message there (a type the bag defines another way).
    """

    def __init__(self, msgtype: str, deserialize: Callable[[bytes], Any], fast: bool = True
                 ) -> None:
        """Nothing decoded yet."""
        self.msgtype, self.deserialize = msgtype, deserialize
        self.fast = fast and msgtype in FAST_TYPES
        self.name_lists: list[tuple[str, ...]] = []
        self._name_ids: dict[tuple[str, ...], int] = {}

    def name_id(self, names: Sequence[str]) -> int:
        """Return the index of a name list in ``name_lists`` (added when new)."""
        key = tuple(names)
        if key not in self._name_ids:
            self._name_ids[key] = len(self.name_lists)
            self.name_lists.append(key)
        return self._name_ids[key]

    def decode(self, raws: Sequence[bytes], times: np.ndarray) -> TopicBatch:
        """Return the columns of a batch of raw messages (bag times ``times``)."""
        packed = _Packed(raws)
        walk = _Walk(packed)
        if not self.fast:
            walk.ok[:] = False
        kind = {JOINT_STATE: self._joint_state, FLOAT64: self._float64, F64_ARRAY: self._array,
                I64_ARRAY: self._array, TRAJECTORY: self._trajectory}[self.msgtype]
        return kind(raws, np.asarray(times, np.int64), packed, walk)

    def _slow(self, raws: Sequence[bytes], walk: _Walk) -> dict[int, Any]:
        """Return rosbags' message of every row the walk did not take."""
        return {int(i): self.deserialize(raws[i]) for i in np.flatnonzero(~walk.ok)}

    def _names(self, packed: _Packed, walk: _Walk,
               names: tuple[np.ndarray, list[tuple[np.ndarray, np.ndarray]]]) -> np.ndarray:
        """
        Return each walked row's name-list index (a row of strings not UTF-8 leaves the walk).

        Rows are grouped by their strings' lengths, then by their bytes, and one row of each group
        is decoded.
        """
        n, items = names
        m = len(n)
        lengths = np.zeros((m, len(items) + 1), np.int64)
        lengths[:, 0] = n
        for k, (_, ln) in enumerate(items):
            lengths[:, k + 1] = np.where(n > k, ln, 0)
        out = np.full(m, -1, np.int64)
        for rows, width in _groups(lengths, np.flatnonzero(walk.ok)):
            count = int(width[0])
            idx = [items[k][0][rows, None] + np.arange(width[k + 1]) for k in range(count)]
            text = packed.buf[np.hstack(idx)] if idx else np.zeros((len(rows), 0), np.uint8)
            for sub, _ in _groups(text, np.arange(len(rows))):
                at = rows[sub]
                first = int(at[0])
                try:
                    key = tuple(
                        bytes(packed.buf[items[k][0][first]:][:width[k + 1]]).decode()
                        for k in range(count)
                    )
                except UnicodeDecodeError:
                    walk.ok[at] = False
                    continue
                out[at] = self.name_id(key)
        return out

    def _header(self, walk: _Walk) -> np.ndarray:
        """Walk a std_msgs/Header; return its stamp in ns."""
        sec, _ = walk.i32()
        nanosec, _ = walk.u32()
        walk.string()
        return sec * 1_000_000_000 + nanosec

    def _joint_state(self, raws: Sequence[bytes], times: np.ndarray, packed: _Packed,
                     walk: _Walk) -> TopicBatch:
        stamps = self._header(walk)
        names = self._names(packed, walk, walk.strings())
        seqs = {f: walk.numbers() for f in ('position', 'velocity', 'effort')}
        walk.finish()
        slow = self._slow(raws, walk)
        for i, msg in slow.items():
            stamps[i] = int(msg.header.stamp.sec) * 1_000_000_000 + int(msg.header.stamp.nanosec)
            names[i] = self.name_id(msg.name)
        arrays = {f: _assemble(packed, walk, seq, {i: getattr(msg, f) for i, msg in slow.items()},
                               np.float64) for f, seq in seqs.items()}
        return TopicBatch(times, stamps, names, arrays, len(slow))

    def _float64(self, raws: Sequence[bytes], times: np.ndarray, packed: _Packed,
                 walk: _Walk) -> TopicBatch:
        bits, _ = walk.u64()
        walk.finish()
        slow = self._slow(raws, walk)
        values = bits.view(np.float64).copy()
        for i, msg in slow.items():
            values[i] = msg.data
        offsets = np.arange(len(values) + 1, dtype=np.int64)
        return TopicBatch(times, arrays={'data': Ragged(values, offsets)}, slow=len(slow))

    def _array(self, raws: Sequence[bytes], times: np.ndarray, packed: _Packed,
               walk: _Walk) -> TopicBatch:
        dims, good = walk.count(1, MAX_ITEMS)
        for k in range(int(dims[good].max(initial=0))):
            more = good & (dims > k)
            walk.string(more)
            walk.u32(more)
            walk.u32(more)
        walk.u32()
        data = walk.numbers()
        walk.finish()
        slow = self._slow(raws, walk)
        dtype = np.float64 if self.msgtype == F64_ARRAY else np.int64
        data_rows = _assemble(packed, walk, data, {i: m.data for i, m in slow.items()}, dtype)
        return TopicBatch(times, arrays={'data': data_rows}, slow=len(slow))

    def _trajectory(self, raws: Sequence[bytes], times: np.ndarray, packed: _Packed,
                    walk: _Walk) -> TopicBatch:
        self._header(walk)
        names = self._names(packed, walk, walk.strings())
        points, good = walk.count(1, MAX_ITEMS)
        first: dict[str, tuple[np.ndarray, np.ndarray, np.ndarray]] = {}
        for k in range(int(points[good].max(initial=0))):
            more = good & (points > k)
            seqs = {f: walk.numbers(more)
                    for f in ('positions', 'velocities', 'accelerations', 'effort')}
            walk.i32(more)
            walk.u32(more)
            if k == 0:
                first = seqs
        if not first:
            zero = np.zeros(len(raws), np.int64)
            first = {f: (zero, zero, zero) for f in ('positions', 'effort')}
        walk.finish()
        slow = self._slow(raws, walk)
        for i, msg in slow.items():
            names[i] = self.name_id(msg.joint_names)
        held = np.where(walk.ok, points, 0)
        for i, msg in slow.items():
            held[i] = len(msg.points)
        arrays = {'points': Ragged(held, np.arange(len(held) + 1, dtype=np.int64))}
        for f in ('positions', 'effort'):
            seq = first[f]
            seq = (seq[0], np.where(points > 0, seq[1], 0), seq[2])
            given = {i: getattr(msg.points[0], f) if msg.points else np.empty(0)
                     for i, msg in slow.items()}
            arrays[f] = _assemble(packed, walk, seq, given, np.float64)
        return TopicBatch(times, None, names, arrays, len(slow))


def _groups(table: np.ndarray, rows: np.ndarray) -> list[tuple[np.ndarray, np.ndarray]]:
    """Return the ``rows`` of a 2-D table that hold the same values: (rows, the values)."""
    if not rows.size:
        return []
    sub = table[rows]
    if (sub == sub[0]).all():
        return [(rows, sub[0])]
    values, inverse = np.unique(sub, axis=0, return_inverse=True)
    inverse = inverse.reshape(-1)
    order = np.argsort(inverse, kind='stable')
    bounds = np.flatnonzero(np.diff(inverse[order])) + 1
    return [(rows[part], values[inverse[part[0]]]) for part in np.split(order, bounds)]
