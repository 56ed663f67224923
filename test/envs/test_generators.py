"""Synthetic datasets: behaviour episodes, the generate entry point and the suite."""

from __future__ import annotations

from dataclasses import fields

import numpy as np
from poem_ros.envs.behaviours import behaviour_policy
from poem_ros.envs.generators import (generate, noisy_linear_episodes, policy_episodes,
                                      random_episodes)
from poem_ros.envs.lqr import lqr_step, LQRParams, thesis_params
from poem_ros.envs.pendulum import pendulum_step, PendulumParams
from poem_ros.envs.systems import lqr_system, make_system, pendulum_system
from poem_ros.settings import load_setup
import pytest

LQR_CFG = {'system': {'name': 'lqr'}, 'gamma': 0.5, 'behavior': {'kind': 'noisy-linear'},
           'initial_state': {'kind': 'uniform', 'low': [-2.0, -2.0], 'high': [2.0, 2.0]}}


def _assert_same(a, b):
    """Two Transitions equal field by field."""
    for f in fields(a):
        np.testing.assert_array_equal(getattr(a, f.name), getattr(b, f.name))


def test_random_episodes_pendulum():
    """Random-action episodes: layout, flags, limits and chained states."""
    params = PendulumParams()
    data = random_episodes(pendulum_system(params), 6, 10, np.random.default_rng(0),
                           [-np.pi, -1.0], [np.pi, 1.0])
    assert len(data) == 60 and data.num_episodes == 6
    np.testing.assert_array_equal(data.episodes, np.repeat(np.arange(6), 10))
    starts = data.states[data.episode_starts]
    assert np.all(np.abs(starts[:, 0]) <= np.pi) and np.all(np.abs(starts[:, 1]) <= 1.0)
    assert np.all(np.abs(data.actions) <= 2.0) and np.unique(data.actions).size == 60
    expected_trunc = np.zeros(60, dtype=bool)
    expected_trunc[9::10] = True
    np.testing.assert_array_equal(data.truncated, expected_trunc)
    assert not data.terminated.any()
    nxt, rew = pendulum_step(params, data.states, data.actions)
    np.testing.assert_array_equal(data.next_states, nxt)
    np.testing.assert_array_equal(data.rewards, rew)
    continuing = ~data.truncated
    np.testing.assert_array_equal(data.next_states[continuing], data.states[1:][continuing[:-1]])


def test_noisy_linear_lqr_transitions():
    """Noisy-linear LQR data satisfy x' = Ax + Bu to 1e-12 with the asked noise."""
    params = thesis_params()
    K = np.diag([-1.2, -1.1])
    data = noisy_linear_episodes(
        lqr_system(params), K, 0.3, 20, 15, np.random.default_rng(1), [-2, -2], [2, 2]
    )
    assert len(data) == 300 and data.state_dim == 2 and data.action_dim == 2
    np.testing.assert_allclose(
        data.next_states, data.states @ params.A.T + data.actions @ params.B.T, rtol=0, atol=1e-12
    )
    _, rew = lqr_step(params, data.states, data.actions)
    np.testing.assert_allclose(data.rewards, rew, rtol=0, atol=1e-12)
    noise = data.actions - data.states @ K.T
    assert 0.25 < noise.std() < 0.35 and abs(noise.mean()) < 0.05


def test_policy_episodes_clips_and_takes_fixed_starts():
    """Given starts are used and logged actions are the clipped ones."""
    params = PendulumParams()
    x0 = np.array([[np.pi, 0.0], [0.1, 0.2]])
    data = policy_episodes(pendulum_system(params), lambda s: np.full((s.shape[0], 1), 5.0), 2,
                           4, np.random.default_rng(0), initial_states=x0)
    np.testing.assert_array_equal(data.states[data.episode_starts], x0)
    assert np.all(data.actions == 2.0)


def test_generate_grid_and_lqr_grid_error():
    """``generate`` builds the grid for the pendulum and refuses it for the LQR."""
    cfg = load_setup()
    data = generate(cfg, grid=(50, 50, 3))
    assert len(data) == 7500
    with pytest.raises(ValueError, match='pendulum'):
        generate(load_setup(overrides=LQR_CFG), grid=(5, 5, 3))


def test_generate_default_pendulum_episodes():
    """``generate`` with the default config gives pendulum episodes from the data box."""
    cfg = load_setup()
    data = generate(cfg, episodes=4, steps=25)
    assert len(data) == 100 and data.num_episodes == 4
    starts = data.states[data.episode_starts]
    assert np.all(np.abs(starts[:, 1]) <= 1.0)


@pytest.mark.parametrize(
    'overrides',
    [
        {},
        LQR_CFG,
        {'behavior': {'kind': 'energy'}},
        {'behavior': {'kind': 'noisy-linear', 'gain': [-1.0, -0.5]}},
    ],
)
def test_generate_is_deterministic(overrides):
    """Same seed, same data; another seed, other data."""
    cfg = load_setup(overrides=overrides)
    a = generate(cfg, episodes=5, steps=12, seed=7)
    b = generate(cfg, episodes=5, steps=12, seed=7)
    c = generate(cfg, episodes=5, steps=12, seed=8)
    _assert_same(a, b)
    assert not np.array_equal(a.states, c.states)


def test_generate_lqr_uses_initial_state_box_and_noisy_linear():
    """For the LQR, generate starts in initial_state's box and logs true transitions."""
    cfg = load_setup(overrides=LQR_CFG)
    data = generate(cfg, episodes=30, steps=5, seed=3)
    starts = data.states[data.episode_starts]
    assert np.all(np.abs(starts) <= 2.0) and np.abs(starts).max() > 1.0
    params = LQRParams.from_config(cfg.system)
    np.testing.assert_allclose(
        data.next_states, data.states @ params.A.T + data.actions @ params.B.T, rtol=0, atol=1e-12
    )
    noise = data.actions - data.states @ np.diag([-1.2, -1.1]).T
    assert 0.2 < noise.std() < 0.4


def test_demonstrations_start_near_hanging_rest_with_noise_and_slips():
    cfg = load_setup(overrides={'behavior': {'noise_std': 0.3, 'slip': 0.2}})
    data = generate(cfg, episodes=10, steps=50, behavior='noisy-energy', seed=0)
    starts = data.states[data.episode_starts]
    assert np.all(np.abs(starts[:, 0] - np.pi) <= 0.3) and np.all(np.abs(starts[:, 1]) <= 0.3)
    expert = behaviour_policy(
        cfg.behavior, make_system(cfg), np.random.default_rng(0), kind='energy'
    )(data.states)
    off = np.abs(data.actions - expert)[:, 0]
    assert 0.1 < float(np.median(off)) < 0.4  # the noise
    assert 0.1 < float(np.mean(off > 1.2)) < 0.3  # and the slips to random torques
    with pytest.raises(ValueError, match='poem generate'):
        behaviour_policy(cfg.behavior, make_system(cfg), np.random.default_rng(0), kind='mixed')


def test_the_suite_stands_for_real_logs():
    from poem_ros.envs.generators import SUITE, suite
    sets = suite(load_setup(), seed=0)
    assert list(sets) == list(SUITE)
    assert [len(d) for d in sets.values()] == [7500, 800, 16000, 8000, 16000]
    assert [d.num_episodes for d in sets.values()] == [7500, 800, 80, 40, 80]
    mixed, demos = sets['mixed-16000'], sets['demos-8000']
    starts = mixed.states[mixed.episode_starts]
    assert np.all(np.abs(starts[40:, 0] - np.pi) <= 0.3)  # the second half: demonstrations
    assert (
        np.abs(starts[:40, 1]).max() > 0.5
    )  # the first: random episodes from the whole start box
    _assert_same(suite(load_setup(), seed=0)['demos-8000'], demos)
    with pytest.raises(ValueError, match='pendulum'):
        suite(load_setup(overrides=LQR_CFG), seed=0)
