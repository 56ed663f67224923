"""The bag layer takes its own sections: a bag written and read from BagSections, no Setup."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from poem_ros.bags import read_bag, state_spec, topic_names, write_bag
from poem_ros.bags.sections import BagSections
from poem_ros.envs.generators import generate
from poem_ros.envs.settings import SystemSettings
from poem_ros.node_settings import TopicSettings
from poem_ros.settings import load_setup

ARM = {'system': {'name': 'lqr'}, 'topics': {'namespace': '/arm', 'joints': ['a', 'b']}}


def test_a_bag_from_its_sections_alone_reads_as_the_configured_one(tmp_path: Path) -> None:
    setup = load_setup(None, overrides=ARM)
    alone = BagSections(system=SystemSettings(name='lqr'),
                        topics=TopicSettings(namespace='/arm', joints=('a', 'b')))
    assert BagSections.of(setup) == alone
    assert topic_names(alone) == topic_names(setup)
    assert state_spec(alone) == state_spec(setup)
    data = generate(setup, episodes=4, steps=6, seed=0)
    write_bag(tmp_path / 'alone', data, alone)
    write_bag(tmp_path / 'setup', data, setup)
    for bag in ('alone', 'setup'):
        for read in (alone, setup):
            got, problems = read_bag(tmp_path / bag, read)
            assert problems == []
            np.testing.assert_array_equal(got.states, data.states)
            np.testing.assert_array_equal(got.actions, data.actions)
            np.testing.assert_array_equal(got.episodes, data.episodes)
