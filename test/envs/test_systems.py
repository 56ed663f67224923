"""
What each System knows of itself.

dimensions, joints, limits, angles, reward, truth and score names.
"""

from __future__ import annotations

import numpy as np
from poem_ros.envs.pendulum import pendulum_step, PendulumParams
from poem_ros.envs.systems import LQRSystem, make_system, PendulumSystem
from poem_ros.errors import UsageError
from poem_ros.settings import load_setup
import pytest


def test_the_pendulum_owns_its_joint_fields_limits_angles_and_reward() -> None:
    setup = load_setup(None, overrides={'system': {'max_torque': 1.5}})
    system = make_system(setup)
    assert isinstance(system, PendulumSystem) and (system.state_dim, system.action_dim) == (2, 1)
    assert system.joints == ('pendulum_joint',) and system.state_fields == ('position', 'velocity')
    assert system.action_high.tolist() == [1.5] and system.state_map('auto').angles == (0,)
    assert system.state_map('raw').angles == ()
    s, a = np.array([[3.0, -1.0], [0.2, 4.0]]), np.array([[2.0], [-0.5]])
    np.testing.assert_array_equal(
        system.reward(s, a), pendulum_step(PendulumParams(max_torque=1.5), s, a)[1]
    )


def test_the_lqr_has_positions_only_unbounded_actions_and_no_grid() -> None:
    setup = load_setup(None, overrides={'system': {'name': 'lqr'}})
    system = make_system(setup)
    assert isinstance(system, LQRSystem) and system.joints == ('x1', 'x2') and not system.bounded
    assert system.state_map('auto').angles == ()
    with pytest.raises(UsageError, match='grid dataset exists only for the pendulum'):
        system.grid((4, 4, 2))
    with pytest.raises(UsageError, match="behavior 'energy'"):
        system.swing_up_policy()


def test_score_names_follow_the_evaluation_settings() -> None:
    """
    A 100-step evaluation is scored as hanging_down_100 everywhere.

    The learning curve read a fixed 500.
    """
    setup = load_setup(
        None, overrides={'evaluate': {'steps': 100, 'gym_episodes': 1, 'gym_steps': 10}}
    )
    system = make_system(setup)
    figures = system.evaluate(lambda s: np.zeros((len(s), 1)))
    assert system.score() == 'hanging_down_100' and set(figures) == {
        'hanging_down_100',
        'gym_mean_10',
    }
    lqr = load_setup(
        None, overrides={'system': {'name': 'lqr'}, 'initial_state': {'kind': 'uniform'}}
    )
    assert make_system(lqr).score() in make_system(lqr).evaluate(lambda x: -0.5 * x)


def test_start_boxes_differ_by_system() -> None:
    pend = load_setup(None, overrides={'initial_state': {'kind': 'uniform'}})
    assert make_system(pend).start_box()[0].tolist() == list(pend.data.initial_low)
    lqr = load_setup(
        None,
        overrides={
            'system': {'name': 'lqr'},
            'initial_state': {'kind': 'uniform', 'low': [-0.3, -0.2]},
        },
    )
    assert make_system(lqr).start_box()[0].tolist() == [-0.3, -0.2]


def test_robot_only_limits_set_on_a_mujoco_model_are_named_with_what_it_reads() -> None:
    pytest.importorskip('mujoco')
    from poem_ros.envs.systems import unread_limits
    from poem_ros.report.arms import arm_setup
    from poem_ros.settings import packaged_config
    arm = arm_setup('reacher', 'random')
    assert unread_limits(arm) is None
    line = unread_limits(arm.override({'system': {'action_low': [-1.0, -1.0],
                                                  'action_high': [1.0, 1.0]}}))
    low = np.round(make_system(arm).action_low, 4).tolist()
    assert line.startswith('system.action_low, system.action_high set but not read by system.name'
                           ' mujoco') and str(low) in line
    assert unread_limits(load_setup(packaged_config('robot.yaml'))) is None
