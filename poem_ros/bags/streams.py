"""The topics of a bag as arrays: what the reader fills, alignment and resampling consume."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

__all__ = ['as_lengths', 'LENGTH', 'Rows', 'StateStream', 'Stream', 'stack_rows']

LENGTH = np.int32
"""How the reader keeps a payload's length: half an int64's bytes, 4 bytes a message on a log of
10⁸; lengths are only compared with a row's width (:func:`as_lengths` clips any beyond int32)."""


def as_lengths(counts: np.ndarray) -> np.ndarray:
    """Return payload lengths as :data:`LENGTH`, those beyond its range clipped to its largest."""
    return np.minimum(counts, np.iinfo(LENGTH).max).astype(LENGTH, copy=False)


@dataclass(frozen=True)
class Rows:
    """
    Ragged 1-D payloads already stacked as they were read.

    An (n, width) matrix, NaN where a payload has another length, and each payload's length (what a
    bag reader fills without keeping a message object).
    """

    values: np.ndarray
    lengths: np.ndarray

    def __len__(self) -> int:
        """Return the number of payloads."""
        return int(self.lengths.size)


@dataclass(frozen=True)
class StateStream:
    """
    The joint_states topic as arrays, in bag-time order.

    ``defects[i]`` is '' or why message i could not be mapped to a state (found while
    extracting, e.g. unknown joint names); its ``states`` row is then ignored.
    """

    stamps: np.ndarray
    times: np.ndarray
    states: np.ndarray
    efforts: Sequence[np.ndarray] | Rows
    defects: Sequence[str] = ()


@dataclass(frozen=True)
class Stream:
    """
    Another topic as bag times (n,) and one 1-D value array per message.

    Or those already stacked.
    """

    times: np.ndarray
    values: Sequence[np.ndarray] | Rows


def stack_rows(
    payloads: Sequence[np.ndarray] | Rows, order: np.ndarray | slice, width: int
) -> tuple[np.ndarray, np.ndarray]:
    """
    Stack ragged 1-D arrays, taken in ``order``, into an (n, width) matrix and lengths.

    NaN where a row has another length. ``order`` a slice: stacked rows are taken as a view.
    """
    if isinstance(payloads, Rows):
        if payloads.values.shape[1] != width:
            raise ValueError(f'payloads stacked {payloads.values.shape[1]} wide, {width} expected')
        return payloads.values[order], payloads.lengths[order]
    if isinstance(order, slice):
        order = np.arange(len(payloads))[order]
    values = [payloads[i] for i in order]
    n = len(values)
    lengths = as_lengths(np.fromiter((np.size(v) for v in values), dtype=np.int64, count=n))
    out = np.full((n, width), np.nan)
    rows = np.flatnonzero(lengths == width)
    if rows.size and width:
        out[rows] = np.stack([np.asarray(values[i], np.float64).reshape(-1) for i in rows])
    return out, lengths
