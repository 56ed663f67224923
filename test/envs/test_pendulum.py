"""
Pendulum-v1 against gymnasium.

The dynamics, the rollout, the evaluation protocol and the swing-up.
"""

from __future__ import annotations

import gymnasium
import numpy as np
from poem_ros.envs.pendulum import (energy_swingup_policy, gym_mean_return, hanging_down_return,
                                    pendulum_grid, pendulum_reward, pendulum_step, PendulumParams,
                                    rollout, wrap_angle)
from poem_ros.settings import load_setup
import pytest


def _gym_step_many(params: PendulumParams, states: np.ndarray, actions: np.ndarray):
    """Step gymnasium's unwrapped Pendulum-v1 from each (state, action), one at a time."""
    env = gymnasium.make('Pendulum-v1', g=params.g)
    raw = env.unwrapped
    raw.dt, raw.m = params.dt, params.m
    setattr(raw, 'l', params.l)  # gymnasium's name for the length
    raw.max_speed, raw.max_torque = params.max_speed, params.max_torque
    env.reset(seed=0)
    nxt, rew = np.empty_like(states), np.empty(states.shape[0])
    for i in range(states.shape[0]):
        raw.state = states[i].copy()
        _, r, _, _, _ = raw.step(actions[i].copy())
        nxt[i], rew[i] = raw.state, r
    env.close()
    return nxt, rew


def _random_inputs(seed: int, n: int = 300):
    """States with θ in [-2π, 2π], θ̇ in [-9, 9] and actions in [-3, 3] (beyond every clip)."""
    rng = np.random.default_rng(seed)
    states = np.column_stack([rng.uniform(-2 * np.pi, 2 * np.pi, n), rng.uniform(-9, 9, n)])
    return states, rng.uniform(-3, 3, (n, 1))


@pytest.mark.parametrize('params', [
    PendulumParams(),
    PendulumParams(dt=0.03, g=9.81, m=1.3, l=0.7, max_torque=1.5, max_speed=6.0),
])
def test_step_matches_gymnasium(params):
    """
    Next state and reward equal gymnasium's bit for bit (1e-9).

    From clipped and unclipped inputs.
    """
    states, actions = _random_inputs(1)
    expected_next, expected_reward = _gym_step_many(params, states, actions)
    next_states, rewards = pendulum_step(params, states, actions)
    np.testing.assert_allclose(next_states, expected_next, rtol=0, atol=1e-9)
    np.testing.assert_allclose(rewards, expected_reward, rtol=0, atol=1e-9)
    np.testing.assert_allclose(pendulum_reward(params, states, actions), rewards, rtol=0, atol=0)


def test_theta_is_not_wrapped_by_step():
    """Like gymnasium, the step lets θ leave (-π, π]."""
    params = PendulumParams()
    nxt, _ = pendulum_step(params, np.array([[3.1, 8.0]]), np.array([[2.0]]))
    assert nxt[0, 0] > np.pi


def test_wrap_angle_range():
    """wrap_angle lands in (-π, π] with hanging down at +π."""
    theta = np.array([np.pi, -np.pi, 3 * np.pi, 0.0, 2 * np.pi + 0.1, -0.1])
    wrapped = wrap_angle(theta)
    np.testing.assert_allclose(wrapped, [np.pi, np.pi, np.pi, 0.0, 0.1, -0.1], atol=1e-12)
    assert np.all((wrapped > -np.pi) & (wrapped <= np.pi))


def test_params_from_config():
    """The pendulum parameters come from cfg.system."""
    cfg = load_setup(overrides={'system': {'g': 9.81, 'dt': 0.02}})
    assert PendulumParams.from_config(cfg.system) == PendulumParams(dt=0.02, g=9.81)


def test_rollout_shapes_and_consistency():
    """``rollout`` has the documented shapes, chains pendulum_step and is deterministic."""
    params = PendulumParams()
    rng = np.random.default_rng(2)
    x0 = np.column_stack([rng.uniform(-np.pi, np.pi, 5), rng.uniform(-1, 1, 5)])
    out = rollout(params, lambda s: -0.5 * s[:, 1:2], x0, 7)
    assert out['states'].shape == (5, 8, 2)
    assert out['actions'].shape == (5, 7, 1)
    assert out['rewards'].shape == (5, 7)
    nxt, rew = pendulum_step(params, out['states'][:, 3], out['actions'][:, 3])
    np.testing.assert_array_equal(nxt, out['states'][:, 4])
    np.testing.assert_array_equal(rew, out['rewards'][:, 3])
    again = rollout(params, lambda s: -0.5 * s[:, 1:2], x0, 7)
    np.testing.assert_array_equal(again['states'], out['states'])


def test_hanging_down_return_of_zero_policy():
    """Doing nothing from hanging down costs π² per step."""
    params = PendulumParams()
    ret = hanging_down_return(params, lambda s: np.zeros((s.shape[0], 1)))
    assert ret == pytest.approx(-500 * np.pi ** 2, rel=1e-12)


def test_gym_mean_return_matches_own_rollout():
    """The gymnasium protocol equals our rollout from the same seeded starts."""
    params = PendulumParams()
    policy = energy_swingup_policy(params)
    starts = []
    for i in range(3):
        env = gymnasium.make('Pendulum-v1')
        env.reset(seed=i)
        starts.append(np.array(env.unwrapped.state))
        env.close()
    own = rollout(params, policy, np.array(starts), 200)['rewards'].sum(axis=1).mean()
    assert gym_mean_return(policy, episodes=3, steps=200) == pytest.approx(own, rel=1e-9)


def test_swingup_reaches_and_holds_upright():
    """The energy swing-up reaches 0.1 rad of upright within 150 steps and stays there."""
    params = PendulumParams()
    policy = energy_swingup_policy(params)
    out = rollout(params, policy, np.array([[np.pi, 0.0]]), 500)
    theta = np.abs(wrap_angle(out['states'][0, :, 0]))
    first = int(np.argmax(theta < 0.1))
    assert theta[first] < 0.1 and first < 150
    assert np.all(theta[first:] < 0.1)
    assert np.all(np.abs(out['actions']) <= params.max_torque)
    assert hanging_down_return(params, policy) > -420.0
    assert gym_mean_return(policy, episodes=5) > -250.0


def test_grid_shape_and_content():
    """The default grid: 7500 one-step episodes, actions {-2, 0, 2}, true next states."""
    params = PendulumParams()
    data = pendulum_grid(params)
    assert len(data) == 7500 and data.state_dim == 2 and data.action_dim == 1
    assert set(np.unique(data.actions)) == {-2.0, 0.0, 2.0}
    np.testing.assert_array_equal(np.unique(data.states[:, 0]), np.linspace(-np.pi, np.pi, 50))
    np.testing.assert_array_equal(np.unique(data.states[:, 1]), np.linspace(-8.0, 8.0, 50))
    nxt, rew = pendulum_step(params, data.states, data.actions)
    np.testing.assert_array_equal(data.next_states, nxt)
    np.testing.assert_array_equal(data.rewards, rew)
    np.testing.assert_array_equal(data.episodes, np.arange(7500))
    assert data.truncated.all() and not data.terminated.any() and data.num_episodes == 7500


def test_grid_custom_shape():
    """The grid follows shape and the torque limit."""
    data = pendulum_grid(PendulumParams(max_torque=1.0), shape=(4, 5, 2))
    assert len(data) == 40 and set(np.unique(data.actions)) == {-1.0, 1.0}
