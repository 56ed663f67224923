"""
The reader's one pass over a bag's layout topics.

A type the bag defines otherwise than ROS 2 Jazzy (the same name, fields in another order) is
decoded by rosbags from the bag's own definition, never walked as Jazzy's; a message that fails to
decode fails the read as it did when the topics were read one after another: the first topic in
layout order (joint_states, reward, episode, commands) that holds one, whatever comes first in the
bag; an index that claims more messages than the bag's bytes could hold sizes nothing by it.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from driver_bags import ARM, arm_config, COMMANDS
import numpy as np
from poem_ros.bags.layout import typestore
from poem_ros.bags.reader import read_bag
from poem_ros.errors import BagError
from poem_ros.settings import load_setup
import pytest
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.typesys import get_types_from_msg, get_typestore, Stores
import yaml

JS = 'sensor_msgs/msg/JointState'
CMD = 'std_msgs/msg/Float64MultiArray'
SWAPPED = 'std_msgs/Header header\nstring[] name\nfloat64[] velocity\nfloat64[] position\n' \
          'float64[] effort'
"""A JointState whose velocity comes before its position."""


def _store(swapped: bool) -> Any:
    """Return Jazzy's types, or the same with the swapped JointState."""
    if not swapped:
        return typestore()
    jazzy, store = typestore(), get_typestore(Stores.EMPTY)
    types = {k: jazzy.fielddefs[k] for k in (
        'std_msgs/msg/Header', 'builtin_interfaces/msg/Time', CMD, 'std_msgs/msg/MultiArrayLayout',
        'std_msgs/msg/MultiArrayDimension')}
    types.update(get_types_from_msg(SWAPPED, JS))
    store.register(types)
    return store


def _write(path: Path, swapped: bool = False, broken: dict[str, int] | None = None,
           steps: int = 300) -> np.ndarray:
    """
    Write an arm's bag (2 episodes of ``steps``); return the positions it logged.

    ``broken``: topic -> the step whose message is cut short.
    """
    ts, rng, broken = _store(swapped), np.random.default_rng(0), broken or {}
    header, time_ = ts.types['std_msgs/msg/Header'], ts.types['builtin_interfaces/msg/Time']
    layout = ts.types['std_msgs/msg/MultiArrayLayout'](dim=[], data_offset=0)
    positions = rng.uniform(-1, 1, (steps, 3))
    with Writer(path, version=9, storage_plugin=StoragePlugin.MCAP) as w:
        c_js = w.add_connection('/joint_states', JS, typestore=ts)
        c_cmd = w.add_connection(COMMANDS, CMD, typestore=ts)
        for k in range(steps):
            t = k * 20_000_000
            stamp = time_(sec=t // 10**9, nanosec=t % 10**9)
            msg = ts.types[JS](header=header(stamp=stamp, frame_id=''), name=list(ARM),
                               position=positions[k], velocity=-positions[k],
                               effort=np.array([]))
            raw = bytes(ts.serialize_cdr(msg, JS))
            w.write(c_js, t + 1000, raw[:9] if broken.get('/joint_states') == k else raw)
            command = ts.types[CMD](layout=layout, data=positions[k] / 2)
            raw = bytes(ts.serialize_cdr(command, CMD))
            w.write(c_cmd, t + 2000, raw[:9] if broken.get(COMMANDS) == k else raw)
    return positions


@pytest.fixture
def cfg() -> Any:
    return load_setup(overrides=arm_config(system={'dt': 0.02}))


def test_a_type_the_bag_defines_otherwise_is_decoded_by_its_own_definition(
        tmp_path: Path, cfg: Any) -> None:
    positions = _write(tmp_path / 'jazzy')
    assert (_write(tmp_path / 'swapped', swapped=True) == positions).all()
    want, _ = read_bag(tmp_path / 'jazzy', cfg)
    got, _ = read_bag(tmp_path / 'swapped', cfg)
    for name in ('states', 'actions', 'rewards', 'next_states', 'episodes'):
        assert getattr(got, name).tobytes() == getattr(want, name).tobytes()
    np.testing.assert_array_equal(got.states[:, :3], positions[:len(got)])
    np.testing.assert_array_equal(got.states[:, 3:], -positions[:len(got)])


@pytest.mark.parametrize(('broken', 'named'), [
    ({'/joint_states': 250, COMMANDS: 3}, JS),   # the commands break first in the bag
    ({COMMANDS: 3}, CMD),
    ({'/joint_states': 0}, JS),
])
def test_the_first_topic_in_layout_order_that_fails_is_what_the_read_says(
        tmp_path: Path, cfg: Any, broken: dict[str, int], named: str) -> None:
    _write(tmp_path / 'bag', broken=broken)
    with pytest.raises(BagError, match=f'corrupt or unreadable: .*{named}'):
        read_bag(tmp_path / 'bag', cfg)


def test_a_lying_index_count_allocates_no_more_than_the_bag_could_hold(
        tmp_path: Path, cfg: Any) -> None:
    positions = _write(tmp_path / 'bag')
    meta = tmp_path / 'bag' / 'metadata.yaml'
    doc = yaml.safe_load(meta.read_text())
    for entry in doc['rosbag2_bagfile_information']['topics_with_message_count']:
        entry['message_count'] = 10 ** 15  # 10^15 rows would be petabytes of columns
    meta.write_text(yaml.safe_dump(doc))
    data, problems = read_bag(tmp_path / 'bag', cfg)
    np.testing.assert_array_equal(data.states[:, :3], positions[:len(data)])
    assert any('metadata counts 1000000000000000 message(s) on /joint_states' in p
               for p in problems)
