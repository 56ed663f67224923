"""Bags: the topic layout, writing and reading rosbag2 bags, and topics -> transitions."""

from __future__ import annotations

from poem_ros.bags.align import StateStream, Stream, align
from poem_ros.errors import BagError
from poem_ros.bags.layout import (
    COMMAND_TYPE,
    EPISODE_TYPE,
    JOINT_STATE_TYPE,
    REWARD_TYPE,
    EpisodeEvent,
    StateSpec,
    TopicNames,
    joint_state_fields,
    state_from_joint_state,
    state_spec,
    topic_names,
)
from poem_ros.bags.reader import bag_custom_data, bag_info, read_bag, read_transitions
from poem_ros.bags.writer import CONFIG_KEY, BagStats, BagWriter, write_bag

__all__ = [
    'COMMAND_TYPE',
    'CONFIG_KEY',
    'EPISODE_TYPE',
    'JOINT_STATE_TYPE',
    'REWARD_TYPE',
    'BagError',
    'BagStats',
    'BagWriter',
    'EpisodeEvent',
    'StateSpec',
    'StateStream',
    'Stream',
    'TopicNames',
    'align',
    'bag_custom_data',
    'bag_info',
    'joint_state_fields',
    'read_bag',
    'read_transitions',
    'state_from_joint_state',
    'state_spec',
    'topic_names',
    'write_bag',
]
