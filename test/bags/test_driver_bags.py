"""
Bags from real drivers.

A robot described by its joints, partial JointState publishers, measured effort.
"""

from __future__ import annotations

import json
from pathlib import Path

from driver_bags import ARM, arm_config, HIGH, LOW, write_arm_bag
import numpy as np
from poem_ros.bags.layout import JointMerger, StateSpec
from poem_ros.bags.reader import bag_info, read_bag, read_transitions
from poem_ros.cli import main as cli
from poem_ros.core.policies import load_state
from poem_ros.envs.systems import make_system
from poem_ros.errors import ConfigError, NoGroundTruthError
from poem_ros.schema import dump_config
from poem_ros.settings import load_setup
import pytest
import torch

SMALL = {
    'method': 'averager',
    'averager': {'components': [2, 3], 'centres': 30, 'distil_steps': 100},
    'optimizer': {'iterations': 3},
    'policy': {'hidden': [8]},
}


@pytest.fixture(scope='module')
def arm(tmp_path_factory) -> tuple[Path, dict]:
    bag = tmp_path_factory.mktemp('arm') / 'bag'
    return bag, write_arm_bag(bag)


def test_every_transition_of_an_arm_bag_with_a_gripper_and_measured_effort(arm) -> None:
    bag, truth = arm
    cfg = load_setup(overrides=arm_config())
    tr, problems = read_bag(bag, cfg)
    e, t = truth['commands'].shape[:2]
    assert (
        tr.states.shape == (e * t, 6) and tr.actions.shape == (e * t, 3) and tr.num_episodes == e
    )
    np.testing.assert_array_equal(tr.actions, truth['commands'].reshape(-1, 3))
    np.testing.assert_array_equal(tr.states, truth['states'][:, :-1].reshape(-1, 6))
    np.testing.assert_array_equal(tr.next_states, truth['states'][:, 1:].reshape(-1, 6))
    np.testing.assert_allclose(
        tr.rewards, make_system(cfg).reward(tr.states, tr.actions), rtol=0, atol=0
    )
    said = ' | '.join(problems)
    assert (
        "naming none of the joints ['shoulder', 'elbow', 'wrist'], only ['gripper_finger']" in said
    )
    assert (
        'joint_states effort ignored: it differs from the commands on 100% of the states' in said
    )
    info = bag_info(bag, cfg)
    assert info['transitions'] == e * t and info['episodes'] == e


def test_bag_info_gives_each_episodes_rates_gaps_and_command_lag(arm) -> None:
    bag, truth = arm
    info = bag_info(bag, load_setup(overrides=arm_config()))
    e, steps = truth['states'].shape[:2]
    sync = info['sync']
    assert [s['episode'] for s in sync] == list(range(e)) and all(
        s['states'] == steps for s in sync
    )
    for s in sync:
        assert s['state_hz'] == pytest.approx(50.0) and s['max_state_gap_ms'] == pytest.approx(
            20.0
        )
        assert s['commands'] == steps - 1 and s['command_hz'] == pytest.approx(
            (steps - 1) / ((steps - 1) * 0.02)
        )
        assert (
            s['command_lag_ms'] == pytest.approx(0.9) and s['rewards'] == 0
        )  # state logged at +0.1 ms, command +1 ms
        assert s['duration_s'] == pytest.approx((steps - 1) * 0.02)
    assert sync[1]['start_s'] == pytest.approx((steps + 50) * 0.02)
    summary = info['sync_summary']
    assert summary['episodes'] == e and summary['episodes_without_commands'] == 0
    assert summary['state_hz_min'] == pytest.approx(50.0) and summary[
        'command_lag_ms_median'
    ] == pytest.approx(0.9)


def test_effort_is_the_action_only_when_asked_or_when_it_is_the_command(arm) -> None:
    bag, truth = arm
    cfg = load_setup(overrides=arm_config(topics={'action_source': 'effort'}))
    tr, problems = read_bag(bag, cfg)
    assert not np.allclose(tr.actions, truth['commands'].reshape(-1, 3)[:len(tr)])
    assert 'commands topic ignored (topics.action_source effort)' in ' | '.join(problems)


def test_joint_trajectory_commands_are_actions_in_joint_order(tmp_path) -> None:
    truth = write_arm_bag(tmp_path / 'traj', episodes=3, steps=20, trajectory=True)
    tr, _ = read_bag(tmp_path / 'traj', load_setup(overrides=arm_config()))
    np.testing.assert_array_equal(tr.actions, truth['commands'].reshape(-1, 3))


def test_partial_messages_merge_into_states_while_every_joint_is_fresh() -> None:
    spec = StateSpec(joints=ARM, fields=('position', 'velocity'), action_dim=3)
    merger = JointMerger(spec, max_age_ns=100)
    first = merger.update(['shoulder', 'elbow'], [1.0, 2.0], [0.1, 0.2], [], 0)[2]
    assert first.startswith("joint(s) ['wrist'] absent: no message so far has a position")
    state, _, why = merger.update(['wrist', 'gripper'], [3.0, 9.0], [0.3, 9.0], [], 50)
    assert why == '' and state.tolist() == [1.0, 2.0, 3.0, 0.1, 0.2, 0.3]
    late = merger.update(['wrist'], [3.5], [0.35], [], 200)[2]
    assert late.startswith("joint(s) ['shoulder', 'elbow'] without a position within")
    assert (
        merger.update(['gripper'], [1.0], [], [], 210)[2] == 'names none of the configured joints'
    )
    assert 'more than once' in merger.update(['elbow', 'elbow'], [1, 1], [1, 1], [], 220)[2]


def test_the_robot_config_is_checked_key_by_key() -> None:
    for bad, match in (
        (arm_config(system={'joints': []}), 'needs system.joints'),
        (arm_config(system={'action_high': [1.0, 1.0]}), 'as many of each'),
        (arm_config(system={'action_low': [-1.0, 5.0, -1.0]}), 'below system.action_high'),
        (arm_config(system={'angle_joints': ['knee']}), "angle_joints \\['knee'\\]"),
        (arm_config(system={'reward_target': [1.0]}), 'reward_target needs 6'),
        (arm_config(system={'state_fields': ['velocity']}), 'must include position'),
    ):
        with pytest.raises(ConfigError, match=match):
            load_setup(overrides=bad)
    fields = {
        'angle_joints': ['elbow'],
        'state_fields': ['position', 'velocity', 'effort'],
        'state_low': [],
        'state_high': [],
        'reward_target': [],
    }
    angled = make_system(load_setup(overrides=arm_config(system=fields)))
    assert angled.state_dim == 9 and angled.angles == (1,) and angled.joints == ARM
    x = np.zeros((2, 9))
    x[0, 1], x[1, 1] = (
        2 * np.pi - 0.3,
        -0.3,
    )  # 0.3 short of a full turn is 0.3 from the target 0, not 6
    np.testing.assert_allclose(angled.reward(x, np.ones((2, 3))), -0.09 - 0.003, rtol=1e-12)


@pytest.mark.slow
def test_poem_learns_an_actor_for_the_arm_within_its_limits_and_says_it_has_no_truth(
    arm, tmp_path, capsys
) -> None:
    bag, _ = arm
    config = tmp_path / 'arm.yaml'
    config.write_text(dump_config(load_setup(overrides=arm_config(**SMALL))))
    assert cli.main(['bag', 'info', str(bag), '--config', str(config), '--json']) == 0
    info = json.loads(capsys.readouterr().out)
    assert info['transitions'] == 6 * 39
    run = tmp_path / 'run'
    assert (
        cli.main(['fit', str(bag), '--config', str(config), '--out', str(run), '--seed', '0']) == 0
    )
    actor, _ = load_state(run / 'actor.state.pt')
    states = torch.as_tensor(np.random.default_rng(1).normal(0, 1e3, size=(256, 6)))
    with torch.no_grad():
        u = actor(states).numpy()
    assert u.shape == (256, 3) and np.all(u >= LOW) and np.all(u <= HIGH)
    exported = torch.export.load(str(run / 'actor.pt2')).module()  # our own file, just written
    np.testing.assert_allclose(exported(states).detach().numpy(), u, rtol=1e-12)
    capsys.readouterr()
    assert cli.main(['evaluate', str(run)]) == 2
    err = capsys.readouterr().err
    assert err.count('\n') == 1 and 'no ground truth' in err
    with pytest.raises(NoGroundTruthError):
        make_system(load_setup(overrides=arm_config())).evaluate(lambda s: s)


def test_bag_export_writes_npz_and_d3rlpys_dataset(arm, tmp_path, capsys) -> None:
    d3rlpy = pytest.importorskip('d3rlpy')
    bag, truth = arm
    config = tmp_path / 'arm.yaml'
    config.write_text(dump_config(load_setup(overrides=arm_config())))
    for fmt, name in (('npz', 'arm.npz'), ('d3rlpy', 'arm.h5')):
        assert (
            cli.main([
                'bag',
                'export',
                str(bag),
                '--config',
                str(config),
                '--out',
                str(tmp_path / name),
                '--format',
                fmt,
            ])
            == 0
        )
    with np.load(tmp_path / 'arm.npz') as z:
        np.testing.assert_array_equal(z['actions'], truth['commands'].reshape(-1, 3))
    with open(tmp_path / 'arm.h5', 'rb') as fh:
        buffer = d3rlpy.dataset.ReplayBuffer.load(fh, d3rlpy.dataset.InfiniteBuffer())
    assert buffer.transition_count == truth['commands'].size // 3 and len(buffer.episodes) == 6
    np.testing.assert_allclose(
        buffer.episodes[0].observations[:-1], truth['states'][0, :-1], rtol=1e-6
    )  # float32


def test_reading_tells_its_progress_and_ends_at_every_message_read(arm) -> None:
    bag, truth = arm
    e, steps = truth['states'].shape[:2]
    seen: list[tuple[int, int]] = []
    read_transitions(
        [bag],
        load_setup(overrides=arm_config()),
        lambda path, done, total: seen.append((done, total)),
    )
    total = e * steps * 3 + e * (
        steps - 1
    )  # the arm's and the gripper's joint_states, the commands
    assert seen[-1] == (total, total) and all(t == total for _, t in seen)
