"""
The streams built from bulk-decoded batches against the reference: rosbags + the merger.

The reference decodes every message with rosbags' deserialiser and takes it through
:class:`~poem_ros.bags.layout.JointMerger` one at a time, as the reader did before it decoded in
bulk; the streams must be the same bit for bit whatever the batch size (the bulk path hands over
to the merger at partial JointStates in the middle of a batch or at its edge).
"""

from __future__ import annotations

from pathlib import Path

from driver_bags import write_arm_bag
import numpy as np
from odd_bags import ARM, write_odd_bag
from poem_ros.bags.cdr_columns import TopicDecoder
from poem_ros.bags.layout import JOINT_STATE_TYPE, StateSpec, TRAJECTORY_TYPE, typestore
from poem_ros.bags.metadata import resolve_bag
from poem_ros.bags.streams import DEFECT, Defects, StateStream, Stream
from poem_ros.bags.topic_streams import StateBuilder, StreamBuilder
import pytest
from rosbags.highlevel import AnyReader

SPECS = {
    'position-velocity': StateSpec(ARM, ('position', 'velocity'), 3),
    'position, 2 actuators': StateSpec(ARM, ('position',), 2),
    'with effort': StateSpec(ARM, ('position', 'velocity', 'effort'), 3),
    'two joints': StateSpec(('wrist', 'shoulder'), ('velocity',), 2),
}


def _read(bag: Path, spec: StateSpec, max_age_ns: int, batch: int, bulk: bool
          ) -> tuple[tuple, dict, Stream, dict]:
    """Return (state findings, name orders, commands, state batches of each kind)."""
    orders: dict[tuple[str, ...], int] = {}
    with AnyReader(resolve_bag(bag)[0], default_typestore=typestore()) as reader:
        topics = {c.topic: c.msgtype for c in reader.connections}
        out = []
        for topic, msgtype in sorted(topics.items()):
            conns = [c for c in reader.connections if c.topic == topic]
            decoder = TopicDecoder(msgtype, lambda raw, t=msgtype: reader.deserialize(raw, t),
                                   fast=bulk)
            if msgtype == JOINT_STATE_TYPE:
                builder = StateBuilder(spec, max_age_ns, decoder.name_lists, orders, bulk)
            else:
                builder = StreamBuilder(spec.action_dim, spec, decoder.name_lists,
                                        trajectory=msgtype == TRAJECTORY_TYPE)
            items = list(reader.messages(connections=conns))
            for start in range(0, len(items), batch):
                part = items[start:start + batch]
                builder.add(decoder.decode([r for _, _, r in part],
                                           np.array([t for _, t, _ in part])))
            out.append(builder)
    states, commands = (out[1], out[0]) if isinstance(out[1], StateBuilder) else out
    return states.result(), orders, commands.result(), states.batches


def _same(a: np.ndarray, b: np.ndarray) -> None:
    """Assert two arrays are equal bit for bit (dtype, shape, NaN where NaN)."""
    assert a.dtype == b.dtype and a.shape == b.shape and a.tobytes() == b.tobytes()


def _same_streams(got: tuple, want: tuple) -> None:
    """Assert two readings of a bag are the same."""
    (s, *found), orders, commands, _ = got
    (r, *found_ref), orders_ref, commands_ref, _ = want
    assert isinstance(s, StateStream) and found == found_ref
    for name in ('stamps', 'times', 'states'):
        _same(getattr(s, name), getattr(r, name))
    _same(s.efforts.values, r.efforts.values)
    _same(s.efforts.lengths, r.efforts.lengths)
    assert list(s.defects) == list(r.defects)
    assert isinstance(s.defects, Defects) and s.defects.codes.dtype == DEFECT  # 2 bytes each
    assert list(orders.items()) == list(orders_ref.items())
    _same(commands.times, commands_ref.times)
    _same(commands.values.values, commands_ref.values.values)
    _same(commands.values.lengths, commands_ref.values.lengths)


@pytest.fixture(scope='module')
def bags(tmp_path_factory) -> dict[str, Path]:
    root = tmp_path_factory.mktemp('odd')
    out = {'odd': root / 'odd', 'odd-trajectory': root / 'odd-t', 'arm': root / 'arm'}
    write_odd_bag(out['odd'], steps=1500)
    write_odd_bag(out['odd-trajectory'], steps=1500, trajectory=True, seed=3)
    write_arm_bag(out['arm'], episodes=3, trajectory=True)
    return out


@pytest.mark.parametrize('spec', SPECS)
@pytest.mark.parametrize('kind', ['odd', 'odd-trajectory', 'arm'])
def test_bulk_streams_are_the_merger_s_whatever_the_batch(bags, kind: str, spec: str) -> None:
    bag = bags[kind]
    want = _read(bag, SPECS[spec], 100_000_000, 10**6, bulk=False)
    assert want[3] == {'bulk': 0, 'merged': 1}
    for batch in (97, 1000, 10**6):
        got = _read(bag, SPECS[spec], 100_000_000, batch, bulk=True)
        _same_streams(got, want)
        if batch == 97 and kind != 'arm' and 'effort' not in SPECS[spec].fields:
            # partial JointStates in a few batches only: the others are taken in bulk
            assert got[3]['bulk'] > got[3]['merged'] > 0
        elif batch == 97 and kind != 'arm':  # the efforts left empty make every batch wait
            assert got[3]['bulk'] == 0
    assert want[0][1] > 0 or kind == 'arm'  # some states could not be made, and said why


def test_a_tiny_age_limit_makes_the_partial_states_wait_the_same_way(bags) -> None:
    spec = SPECS['position-velocity']
    want = _read(bags['odd'], spec, 1, 10**6, bulk=False)
    got = _read(bags['odd'], spec, 1, 131, bulk=True)
    _same_streams(got, want)
    assert 'topics.joint_max_age' in ' '.join(want[0][0].defects)
