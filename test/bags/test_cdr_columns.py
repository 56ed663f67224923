"""
Bulk CDR decoding against rosbags' own deserialiser, message by message and bit for bit.

On the project's bags (written by poem_ros, by the drivers' helper, the odd-layout helper; mcap and
sqlite3, compressed or not) and on hand-built messages: partial JointStates, empty arrays,
big-endian ones, strings of every length, MultiArray dimensions, trajectories of 0 to 3 points;
and on damaged ones, which must go to rosbags (and raise what it raises), never be read past their
end.
"""

from __future__ import annotations

from pathlib import Path
import struct
from typing import Any

from driver_bags import write_arm_bag
import numpy as np
from odd_bags import write_odd_bag
from poem_ros.bags.cdr_columns import (FAST_TYPES, MAX_ITEMS, same_definition, TopicBatch,
                                       TopicDecoder)
from poem_ros.bags.layout import typestore
from poem_ros.bags.metadata import resolve_bag
from poem_ros.bags.writer import write_bag
from poem_ros.envs.generators import generate
from poem_ros.settings import load_setup
import pytest
from rosbags.highlevel import AnyReader
from rosbags.serde import SerdeError
from rosbags.typesys import get_typestore, Stores

JS, F64, F64A, I64A, TRAJ = FAST_TYPES
TS = typestore()
T = TS.types


def _bits(a: Any) -> bytes:
    """Return the bits of a number or array as float64 / int64 the reader would hold."""
    arr = np.asarray(a)
    return arr.astype(arr.dtype if arr.dtype.kind in 'iu' else np.float64).tobytes()


def _check(decoder: TopicDecoder, batch: TopicBatch, msgs: list[Any]) -> None:
    """Assert that every row of a batch is what rosbags decoded into ``msgs``."""
    a = batch.arrays
    for i, msg in enumerate(msgs):
        if decoder.msgtype == JS:
            stamp = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
            assert batch.stamps[i] == stamp
            assert decoder.name_lists[batch.names[i]] == tuple(msg.name)
            for f in ('position', 'velocity', 'effort'):
                assert a[f].row(i).tobytes() == _bits(getattr(msg, f)), (i, f)
        elif decoder.msgtype == F64:
            assert a['data'].row(i).tobytes() == _bits([msg.data])
        elif decoder.msgtype in (F64A, I64A):
            assert a['data'].row(i).dtype == msg.data.dtype
            assert a['data'].row(i).tobytes() == msg.data.tobytes()
        else:
            assert decoder.name_lists[batch.names[i]] == tuple(msg.joint_names)
            assert a['points'].row(i).tolist() == [len(msg.points)]
            for f in ('positions', 'effort'):
                want = getattr(msg.points[0], f) if msg.points else np.empty(0)
                assert a[f].row(i).tobytes() == _bits(want), (i, f)


def _decode(msgtype: str, raws: list[bytes]) -> tuple[TopicDecoder, TopicBatch]:
    """Decode raw messages the bulk way, with rosbags for what the walk does not take."""
    decoder = TopicDecoder(msgtype, lambda raw: TS.deserialize_cdr(raw, msgtype))
    return decoder, decoder.decode(raws, np.arange(len(raws)))


def _bag_topics(bag: Path) -> int:
    """Check every topic of a bag in batches of 777; return how many messages were checked."""
    seen = 0
    with AnyReader(resolve_bag(bag)[0], default_typestore=TS) as reader:
        for topic in sorted({c.topic for c in reader.connections}):
            conns = [c for c in reader.connections if c.topic == topic]
            msgtype = conns[0].msgtype
            assert same_definition(reader.typestore, TS, msgtype)
            decoder = TopicDecoder(msgtype, lambda raw, t=msgtype: reader.deserialize(raw, t))
            items = list(reader.messages(connections=conns))
            for start in range(0, len(items), 777):
                part = items[start:start + 777]
                batch = decoder.decode([r for _, _, r in part], np.array([t for _, t, _ in part]))
                assert batch.slow == 0  # every message of these bags is taken by the walk
                assert batch.times.tolist() == [t for _, t, _ in part]
                _check(decoder, batch, [reader.deserialize(r, msgtype) for _, _, r in part])
                seen += len(part)
    return seen


@pytest.mark.parametrize(('storage', 'compression'), [('mcap', None), ('mcap', 'message'),
                                                      ('sqlite3', None), ('sqlite3', 'file')])
def test_the_bags_poem_writes_decode_as_rosbags_decodes_them(
        tmp_path: Path, storage: str, compression: str | None) -> None:
    cfg = load_setup('config/pendulum.yaml')
    bag = tmp_path / 'bag'
    write_bag(bag, generate(cfg, grid=(6, 6, 2)), cfg, storage=storage, compression=compression)
    assert _bag_topics(bag) > 200


@pytest.mark.parametrize('kind', ['arm', 'arm-trajectory', 'odd', 'odd-trajectory', 'odd-sqlite3'])
def test_drivers_bags_and_every_odd_layout_decode_as_rosbags_decodes_them(
        tmp_path: Path, kind: str) -> None:
    bag = tmp_path / 'bag'
    if kind.startswith('arm'):
        write_arm_bag(bag, episodes=2, trajectory=kind.endswith('trajectory'))
    else:
        write_odd_bag(bag, steps=700, trajectory=kind.endswith('trajectory'),
                      storage='sqlite3' if kind.endswith('sqlite3') else 'mcap')
    assert _bag_topics(bag) > 200


def _joint_state(names: list[str], pos: list[float], vel: list[float], eff: list[float],
                 frame: str = '', sec: int = 1, nanosec: int = 2) -> Any:
    """Return a JointState message."""
    header = T['std_msgs/msg/Header'](stamp=T['builtin_interfaces/msg/Time'](
        sec=sec, nanosec=nanosec), frame_id=frame)
    return T[JS](header=header, name=names, position=np.array(pos, np.float64),
                 velocity=np.array(vel, np.float64), effort=np.array(eff, np.float64))


ODD_STATES = [
    _joint_state([], [], [], []),
    _joint_state(['a'], [1.0], [], []),
    _joint_state(['a', 'b'], [1.0, 2.0], [3.0], [], frame='x' * 7),
    _joint_state(['ü', '', 'c' * 9], [np.nan, -0.0, np.inf], [1e-310, 2, 3], [4, 5, 6],
                 frame='bäse', sec=-5, nanosec=999_999_999),
    _joint_state(['a\x00b', 'b'], [], [1.0, 2.0], [], sec=2**31 - 1, nanosec=2**32 - 1),
    _joint_state([f'j{k}' for k in range(40)], list(range(40)), [], list(range(40)),
                 frame='y' * 100),
]


def _nan_with_payload() -> float:
    """Return a NaN whose mantissa bits are not the default ones (they must survive)."""
    return struct.unpack('<d', struct.pack('<Q', 0x7FF0_0000_0000_0ABC))[0]


def test_odd_joint_states_in_both_byte_orders_decode_bit_for_bit() -> None:
    msgs = ODD_STATES + [_joint_state(['p'], [_nan_with_payload()], [], [])]
    raws, want = [], []
    for little in (True, False):
        for msg in msgs:
            raws.append(bytes(TS.serialize_cdr(msg, JS, little_endian=little)))
            want.append(msg)
    decoder, batch = _decode(JS, raws)
    assert batch.slow == 0
    _check(decoder, batch, [TS.deserialize_cdr(r, JS) for r in raws])
    assert batch.arrays['position'].row(len(msgs) - 1).view(np.uint64)[0] == 0x7FF0_0000_0000_0ABC
    assert decoder.name_lists[batch.names[4]] == ('a\x00b', 'b')


def _layout(dims: int) -> Any:
    """Return a MultiArrayLayout of ``dims`` dimensions with labels of growing length."""
    dim = T['std_msgs/msg/MultiArrayDimension']
    return T['std_msgs/msg/MultiArrayLayout'](
        dim=[dim(label='d' * k, size=k, stride=2 * k) for k in range(dims)], data_offset=dims)


def test_arrays_with_and_without_dimensions_and_float64s_decode_bit_for_bit() -> None:
    for msgtype, dtype in ((F64A, np.float64), (I64A, np.int64)):
        msgs = [T[msgtype](layout=_layout(k % 4), data=np.arange(k % 5, dtype=dtype) * 3 - 7)
                for k in range(23)]
        raws = [bytes(TS.serialize_cdr(m, msgtype, little_endian=k % 3 > 0))
                for k, m in enumerate(msgs)]
        decoder, batch = _decode(msgtype, raws)
        assert batch.slow == 0
        _check(decoder, batch, msgs)
    msgs = [T[F64](data=v) for v in (0.0, -0.0, 1.5, np.inf, _nan_with_payload())]
    raws = [bytes(TS.serialize_cdr(m, F64, little_endian=k != 2)) for k, m in enumerate(msgs)]
    decoder, batch = _decode(F64, raws)
    assert batch.slow == 0
    _check(decoder, batch, msgs)


def _trajectory(names: list[str], points: list[tuple[list[float], list[float]]]) -> Any:
    """Return a JointTrajectory of points given as (positions, effort)."""
    point = T['trajectory_msgs/msg/JointTrajectoryPoint']
    duration = T['builtin_interfaces/msg/Duration']
    header = T['std_msgs/msg/Header'](stamp=T['builtin_interfaces/msg/Time'](sec=3, nanosec=4),
                                      frame_id='world')
    return T[TRAJ](header=header, joint_names=names, points=[
        point(positions=np.array(p, np.float64), velocities=np.array([1.0] * (k % 2)),
              accelerations=np.array([]), effort=np.array(e, np.float64),
              time_from_start=duration(sec=k, nanosec=k)) for k, (p, e) in enumerate(points)])


def test_trajectories_of_any_number_of_points_decode_bit_for_bit() -> None:
    msgs = [
        _trajectory([], []),
        _trajectory(['a', 'b'], []),
        _trajectory(['a', 'b'], [([1.0, 2.0], [])]),
        _trajectory(['b', 'a'], [([], [3.0, 4.0]), ([5.0], [6.0])]),
        _trajectory(['ä'], [([7.0], [8.0])] * 3),
    ]
    raws = [bytes(TS.serialize_cdr(m, TRAJ, little_endian=k != 3)) for k, m in enumerate(msgs)]
    decoder, batch = _decode(TRAJ, raws)
    assert batch.slow == 0
    _check(decoder, batch, msgs)


def _outcome(msgtype: str, raw: bytes) -> Any:
    """Return rosbags' message of ``raw``, or the type and text of what it raises."""
    try:
        return TS.deserialize_cdr(raw, msgtype)
    except SerdeError as exc:
        return (type(exc), str(exc))


def _hostile(raw: bytes) -> list[bytes]:
    """Return damaged copies of a message: every truncation, every uint32 made huge, more."""
    out = [raw[:n] for n in range(len(raw))]
    for at in range(4, len(raw) - 3, 4):
        for word in (0xFFFF_FFFF, 0x7FFF_FFFF, 0x0100_0000, len(raw)):
            out.append(raw[:at] + struct.pack('<I', word) + raw[at + 4:])
    out += [raw + bytes(4), raw + bytes(9), b'\x01\x01' + raw[2:], b'\x00\x02' + raw[2:]]
    out += [raw[:k] + b'\xff' + raw[k + 1:] for k in range(4, len(raw))]
    return out


@pytest.mark.parametrize('msgtype', FAST_TYPES)
def test_damaged_messages_go_to_rosbags_and_fail_as_it_fails(msgtype: str) -> None:
    sample = {JS: ODD_STATES[3], F64: T[F64](data=1.25), F64A: T[F64A](
        layout=_layout(2), data=np.array([1.0, 2.0])), I64A: T[I64A](
        layout=_layout(1), data=np.array([3, 4])), TRAJ: _trajectory(
        ['a', 'b'], [([1.0, 2.0], [3.0]), ([], [])])}[msgtype]
    good = bytes(TS.serialize_cdr(sample, msgtype))
    refused = taken = 0
    for raw in _hostile(good):
        want = _outcome(msgtype, raw)
        decoder = TopicDecoder(msgtype, lambda r: TS.deserialize_cdr(r, msgtype))
        if isinstance(want, tuple):
            with pytest.raises(SerdeError) as caught:
                decoder.decode([good, raw, good], np.arange(3))
            assert (type(caught.value), str(caught.value)) == want
            refused += 1
        else:
            batch = decoder.decode([good, raw, good], np.arange(3))
            _check(decoder, batch, [sample, want, sample])
            taken += batch.slow == 0
    assert refused > len(good) and taken > 0


def test_a_sequence_longer_than_the_walk_takes_goes_to_rosbags() -> None:
    msg = _joint_state([f'n{k}' for k in range(MAX_ITEMS + 1)], [], [], [])
    raw = bytes(TS.serialize_cdr(msg, JS))
    decoder, batch = _decode(JS, [raw, bytes(TS.serialize_cdr(ODD_STATES[1], JS))])
    assert batch.slow == 1
    _check(decoder, batch, [msg, ODD_STATES[1]])


def test_a_type_defined_otherwise_than_in_jazzy_is_all_rosbags() -> None:
    noetic = get_typestore(Stores.ROS1_NOETIC)  # its Header has a seq
    assert not same_definition(noetic, TS, JS)
    assert same_definition(get_typestore(Stores.ROS2_HUMBLE), TS, JS)
    assert not same_definition(TS, TS, 'poem_ros/msg/Nothing')
    raws = [bytes(TS.serialize_cdr(m, JS)) for m in ODD_STATES]
    decoder = TopicDecoder(JS, lambda r: TS.deserialize_cdr(r, JS), fast=False)
    batch = decoder.decode(raws, np.arange(len(raws)))
    assert batch.slow == len(raws)
    _check(decoder, batch, ODD_STATES)
