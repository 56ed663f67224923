"""
Defect codes: why a state message made no state, 2 bytes a message, read back as the texts.

The coder numbers texts in the order they first appear ('' is 0); past the kinds a stream tells
apart one text stands for the rest; any sequence of texts codes to the same arrays.
"""

from __future__ import annotations

import numpy as np
from poem_ros.bags import streams
from poem_ros.bags.streams import DEFECT, defect_codes, DefectCoder, Defects


def test_texts_are_coded_in_the_order_they_first_appear_and_read_back() -> None:
    coder = DefectCoder()
    texts = np.array(['', 'no shoulder', '', 'stale', 'no shoulder', ''], dtype=object)
    codes = coder.codes(texts)
    assert codes.dtype == DEFECT and codes.tolist() == [0, 1, 0, 2, 1, 0]
    assert coder.code('stale') == 2 and coder.code('new') == 3
    defects = coder.defects(codes)
    assert list(defects) == texts.tolist() and len(defects) == 6
    assert defects[3] == 'stale' and defects[1:4] == ['no shoulder', '', 'stale']
    assert defects.codes.nbytes == 2 * len(defects)


def test_any_sequence_codes_to_the_same_arrays() -> None:
    texts = ['', 'stale', '', 'no wrist', 'stale']
    codes, kinds = defect_codes(texts, len(texts))
    assert codes.tolist() == [0, 1, 0, 2, 1] and kinds == ('', 'stale', 'no wrist')
    again = Defects(codes, kinds)
    assert defect_codes(again, 5)[0] is codes and list(again) == texts
    empty, none = defect_codes((), 4)
    assert empty.tolist() == [0, 0, 0, 0] and none == ('',)


def test_past_the_kinds_told_apart_one_text_stands_for_the_rest(monkeypatch) -> None:
    monkeypatch.setattr(streams, 'MAX_DEFECTS', 3)
    coder = DefectCoder()
    codes = [coder.code(t) for t in ('a', 'b', 'c', 'd', 'a')]
    assert codes == [1, 2, 3, 3, 1]
    assert coder.texts == ['', 'a', 'b', streams.OTHER_DEFECTS]
