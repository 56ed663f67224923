"""The topics of a bag as arrays: what the reader fills, alignment and resampling consume."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

__all__ = ['as_lengths', 'DEFECT', 'DefectCoder', 'Defects', 'defect_codes', 'LENGTH', 'Rows',
           'StateStream', 'Stream', 'stack_rows']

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


DEFECT = np.uint16
"""A state message's defect code: 2 bytes a message where a str reference takes 8."""

MAX_DEFECTS = int(np.iinfo(DEFECT).max)
"""Kinds of defect a stream tells apart; beyond them one text stands for the rest."""

OTHER_DEFECTS = f'another reason (more than {MAX_DEFECTS} kinds in this log)'


@dataclass(frozen=True)
class Defects(Sequence[str]):
    """
    Why each state message made no state, as codes into ``texts`` (``texts[0]`` is '': mapped).

    Reads as the sequence of texts; :func:`defect_codes` hands its arrays on without a copy.
    """

    codes: np.ndarray
    texts: tuple[str, ...]

    def __len__(self) -> int:
        """Return the number of messages."""
        return int(self.codes.size)

    def __getitem__(self, i):  # type: ignore[override]  # int or slice, as a list answers
        """Return message i's text (a list of them for a slice)."""
        if isinstance(i, slice):
            return [self.texts[c] for c in self.codes[i].tolist()]
        return self.texts[int(self.codes[i])]

    def __iter__(self):  # type: ignore[override]  # texts, in message order
        """Iterate the texts in message order."""
        return iter([self.texts[c] for c in self.codes.tolist()])


class DefectCoder:
    """Codes defect texts as a stream is read: '' is 0, each new text the next code."""

    def __init__(self) -> None:
        """Only '' known."""
        self.texts: list[str] = ['']
        self._code: dict[str, int] = {'': 0}

    def code(self, text: str) -> int:
        """Return the code of ``text``: new the first time, past MAX_DEFECTS one for the rest."""
        got = self._code.get(text)
        if got is None:
            if len(self.texts) >= MAX_DEFECTS:
                text = OTHER_DEFECTS
                if text in self._code:
                    return self._code[text]
            got = self._code[text] = len(self.texts)
            self.texts.append(text)
        return got

    def codes(self, texts: np.ndarray) -> np.ndarray:
        """Return the codes of an object array of texts, new kinds in order of appearance."""
        out = np.zeros(texts.size, DEFECT)
        bad = np.flatnonzero(texts != '')
        if bad.size:
            kinds, first, inverse = np.unique(texts[bad], return_index=True, return_inverse=True)
            lut = np.zeros(kinds.size, DEFECT)
            for k in np.argsort(first, kind='stable').tolist():
                lut[k] = self.code(str(kinds[k]))
            out[bad] = lut[inverse]
        return out

    def defects(self, codes: np.ndarray) -> Defects:
        """Return the stream's defects from its codes."""
        return Defects(codes, tuple(self.texts))


def defect_codes(defects: Sequence[str], n: int) -> tuple[np.ndarray, tuple[str, ...]]:
    """
    Return the codes of ``n`` messages' defects and the texts they index (0: mapped).

    A :class:`Defects` hands over its own arrays; any other sequence (empty: every message
    mapped) is coded here.
    """
    if isinstance(defects, Defects):
        return defects.codes, defects.texts
    if not len(defects):
        return np.zeros(n, DEFECT), ('',)
    coder = DefectCoder()
    codes = coder.codes(np.asarray(list(defects), dtype=object))
    return codes, tuple(coder.texts)


@dataclass(frozen=True)
class StateStream:
    """
    The joint_states topic as arrays, in bag-time order.

    ``defects[i]`` is '' or why message i could not be mapped to a state (found while
    extracting, e.g. unknown joint names); its ``states`` row is then ignored. The reader fills
    a :class:`Defects`; any sequence of texts will do.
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
