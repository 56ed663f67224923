"""`poem bag export --format minari`: Minari reads back every transition, episode by episode."""

from __future__ import annotations

import os

import numpy as np
from poem_ros.baselines.minari_export import export_minari, minari_id
from poem_ros.core.dataset import Transitions
from poem_ros.envs.generators import generate
from poem_ros.envs.systems import make_system
from poem_ros.errors import UsageError
from poem_ros.settings import load_setup
import pytest

minari = pytest.importorskip('minari')


def test_every_transition_comes_back_from_minari(tmp_path, monkeypatch) -> None:
    cfg = load_setup(None)
    data = generate(cfg, episodes=5, steps=12, behavior='random', seed=0)
    keep = np.ones(len(data), dtype=bool)
    keep[[3, 30]] = False  # two dropped transitions cut two episodes in two
    data = data.subset(keep)
    system = make_system(cfg)
    where = export_minari(data, tmp_path, minari_id('my bag!'), system.state_box(),
                          (system.action_low, system.action_high))
    assert (
        where == tmp_path / 'poem_ros' / 'my_bag-v0' and 'MINARI_DATASETS_PATH' not in os.environ
    )
    monkeypatch.setenv('MINARI_DATASETS_PATH', str(tmp_path))
    dataset = minari.load_dataset('poem_ros/my_bag-v0')
    assert dataset.total_steps == len(data) and dataset.total_episodes == 7
    episodes = list(dataset.iterate_episodes())
    states = np.concatenate([e.observations[:-1] for e in episodes])
    nexts = np.concatenate([e.observations[1:] for e in episodes])
    back = Transitions(
        states,
        np.concatenate([e.actions for e in episodes]),
        np.concatenate([e.rewards for e in episodes]),
        nexts,
        np.concatenate([e.terminations for e in episodes]),
        np.zeros(len(states), bool),
        np.zeros(len(states), np.int64),
    )
    np.testing.assert_array_equal(back.states, data.states)
    np.testing.assert_array_equal(back.next_states, data.next_states)
    np.testing.assert_array_equal(back.actions, data.actions)
    np.testing.assert_array_equal(back.rewards, data.rewards)
    assert all(e.truncations[-1] or e.terminations[-1] for e in episodes)
    with pytest.raises(UsageError, match='exists already'):
        export_minari(data, tmp_path, 'poem_ros/my_bag-v0', system.state_box(),
                      (system.action_low, system.action_high))
