"""Bags: the topic layout, writing and reading rosbag2 bags, and topics -> transitions."""

from __future__ import annotations

from poem_ros.bags.align import align, StateStream, Stream
from poem_ros.bags.layout import (COMMAND_TYPE, EPISODE_TYPE, EpisodeEvent, joint_state_fields,
                                  JOINT_STATE_TYPE, REWARD_TYPE, state_from_joint_state,
                                  state_spec, StateSpec, topic_names, TopicNames)
from poem_ros.bags.reader import bag_custom_data, bag_info, read_bag, read_transitions
from poem_ros.bags.writer import BagStats, BagWriter, CONFIG_KEY, write_bag
from poem_ros.errors import BagError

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
