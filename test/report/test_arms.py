"""The arm suite: each arm's setup, its references and a bench row at a small size."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
from poem_ros.envs.systems import make_system
from poem_ros.errors import UsageError
from poem_ros.report.arms import (arm_setup, ARMS, arms_table, bench_arms, check_choices,
                                  DATA_KINDS, widened)
from poem_ros.settings import load_setup, packaged_config
import pytest

pytest.importorskip('mujoco')


@pytest.mark.parametrize('arm, joints', [('reacher', 2), ('arm3', 3), ('arm7', 7)])
def test_each_arm_keeps_robot_yamls_learning_sections(arm: str, joints: int) -> None:
    base = load_setup(packaged_config('robot.yaml'))
    setup = arm_setup(arm, 'noisy-energy')
    system = make_system(setup)
    assert len(system.joints) == joints and system.state_dim == 2 * joints
    for section in ('method', 'gamma', 'mixture', 'rollout', 'policy', 'optimizer'):
        assert getattr(setup, section) == getattr(base, section), section
    assert setup.behavior.kind == 'noisy-energy' and setup.initial_state.kind == 'data'


def test_a_bench_row_is_judged_against_its_references(tmp_path: Path) -> None:
    small = {'data': {'episodes': 10}, 'evaluate': {'gym_episodes': 3},
             'rollout': {'components': [1], 'lqr_starts': 1}, 'optimizer': {'iterations': 2}}
    lines: list[str] = []
    result = bench_arms(tmp_path, ['reacher'], ['noisy-energy'], [0], ['rollout'], 1000,
                        lines.append, small)
    (row,) = result['rows']
    assert row['return'] / row['lqr'] == pytest.approx(row['cost_over_lqr'])
    assert row['return'] > row['zero'] and row['transitions'] == 10 * 50
    assert (tmp_path / 'reacher-noisy-energy' / 'rollout-s0' / 'actor.pt2').is_file()
    assert json.loads((tmp_path / 'arms.json').read_text())['rows'][0]['seed'] == 0
    assert np.isfinite(row['j_hat']) and 'spearman' in row   # judged candidate by candidate
    table = arms_table(result)
    assert table.splitlines()[2].startswith('| reacher | noisy-energy | rollout |')
    assert set(ARMS) == {'reacher', 'arm3', 'arm7'} and 'mixed' in DATA_KINDS


def test_a_widened_arm_logs_and_is_judged_over_target_plus_minus_the_width() -> None:
    setup = widened(arm_setup('arm3', 'random'), 0.5, 10_000)
    target = np.asarray(ARMS['arm3']['system']['reward_target'])
    spread = np.array([0.5, 0.5, 0.5, 0.1, 0.1, 0.1])
    np.testing.assert_allclose(setup.data.initial_low, target - spread)
    np.testing.assert_allclose(setup.data.initial_high, target + spread)
    assert setup.data.episodes * setup.data.steps == 10_000
    low, high = make_system(setup).start_box()   # the judged starts come from the same box
    np.testing.assert_allclose(low, target - spread)
    assert widened(arm_setup('arm3', 'random'), None, None) == arm_setup('arm3', 'random')


def test_your_own_robot_benches_from_its_config_beside_the_shipped_arms(tmp_path: Path) -> None:
    config = str(packaged_config('robot_mujoco.yaml'))
    check_choices([config, 'arm3'], ['random'], ['rollout'])
    with pytest.raises(UsageError, match='or a config file'):
        arm_setup('arm9', 'random')
    setup = arm_setup(config, 'mixed')
    assert setup.system == load_setup(config).system and setup.behavior.kind == 'mixed'
    small = {'data': {'episodes': 6}, 'evaluate': {'gym_episodes': 3},
             'rollout': {'components': [1], 'lqr_starts': 1}, 'optimizer': {'iterations': 2}}
    result = bench_arms(tmp_path, [config], ['random'], [0], ['rollout'], 1000, lambda _: None,
                        small)
    (row,) = result['rows']
    assert row['arm'] == 'robot_mujoco' and row['transitions'] == 6 * 50
    assert (tmp_path / 'robot_mujoco-random' / 'rollout-s0' / 'actor.pt2').is_file()
