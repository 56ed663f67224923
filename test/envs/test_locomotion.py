"""
Gymnasium's v5 locomotion tasks as MuJoCo systems, and their D4RL-style logs.

Step for step gymnasium's own env; the logs as D4RL made them; D4RL's normalisation.
"""

from __future__ import annotations

import numpy as np
from poem_ros.envs.generators import gym_log
from poem_ros.envs.locomotion import d4rl_score, GYM_TASKS, LOCOMOTION
from poem_ros.envs.systems import make_system
from poem_ros.settings import load_setup, packaged_config
import pytest

gym = pytest.importorskip('gymnasium')
pytest.importorskip('mujoco')

CONFIGS = {'half-cheetah': 'half_cheetah.yaml', 'hopper': 'hopper.yaml',
           'walker2d': 'walker2d.yaml'}


def _task(task: str, episodes: int = 3, steps: int = 120):
    cfg = load_setup(packaged_config(CONFIGS[task]),
                     overrides={'evaluate': {'gym_episodes': episodes, 'gym_steps': steps}})
    return cfg, make_system(cfg)


def _gym_return(env_id: str, policy, seed: int, steps: int) -> tuple[float, int, np.ndarray]:
    """Return gymnasium's own episode: its return, its length, its first observation."""
    env = gym.make(env_id).unwrapped
    obs, _ = env.reset(seed=seed)
    first, total = obs, 0.0
    for t in range(steps):
        state = np.r_[env.data.qpos, env.data.qvel]
        obs, r, terminated, _, _ = env.step(policy(state[None])[0])
        total += r
        if terminated:
            return total, t + 1, first
    return total, steps, first


@pytest.mark.parametrize('task', sorted(LOCOMOTION))
def test_an_episode_is_gymnasiums_own_episode(task: str) -> None:
    cfg, system = _task(task)
    spec = LOCOMOTION[task]
    gain = np.random.default_rng(1).normal(0.0, 0.3, (system.action_dim, system.state_dim))
    gain[:, 0] = 0.0  # the actor never sees rootx

    def policy(s: np.ndarray) -> np.ndarray:  # row by row alike: a matmul rounds by batch size
        x = np.asarray(s).reshape(-1, system.state_dim)
        return np.tanh((x[:, None, :] * gain[None]).sum(axis=-1))

    ours = system.evaluate(policy)
    truth = [_gym_return(spec.gym_id, policy, seed, 120) for seed in range(3)]
    np.testing.assert_allclose(ours['returns'], [t[0] for t in truth], rtol=0, atol=1e-9)
    starts = system.starts(3)
    for (_, _, obs), start in zip(truth, starts):
        velocity = start[system.state_dim // 2:]
        clipped = velocity if task == 'half-cheetah' else np.clip(velocity, -10, 10)
        np.testing.assert_allclose(obs, np.r_[start[1:system.state_dim // 2], clipped], atol=0)
    assert ours['d4rl_score'] == pytest.approx(float(spec.normalised(ours[system.score()])))
    assert system.translations == (0,) and system.state_map('auto').model_dim == (
        system.state_dim - 1 + len(system.angles))  # rootx left out, a free pitch as (cos, sin)


def test_hopper_terminates_where_gymnasium_does() -> None:
    cfg, system = _task('hopper')
    rng = np.random.default_rng(0)
    log = gym_log(system, lambda s: rng.uniform(-1, 1, (len(s), 3)), 400, 1000,
                  np.random.default_rng(3))
    assert len(log) == 400 and log.terminated.sum() >= 5  # a random hopper falls in tens of steps
    ends = np.flatnonzero(log.terminated)
    for i in ends[:3]:
        z, angle = log.next_states[i, 1], log.next_states[i, 2]
        assert not (z > 0.7 and -0.2 < angle < 0.2)
        assert not LOCOMOTION['hopper'].is_healthy(log.next_states[i, :6], log.next_states[i, 6:])
    assert log.truncated[-1] != log.terminated[-1]


def test_a_log_is_d4rls_count_cut_in_its_last_episode_and_seeded() -> None:
    cfg, system = _task('half-cheetah')
    policy_rng = np.random.default_rng(0)

    def policy(s: np.ndarray) -> np.ndarray:
        return policy_rng.uniform(-1, 1, (len(s), 6))

    log = gym_log(system, policy, 250, 100, np.random.default_rng(5))
    assert len(log) == 250 and log.num_episodes == 3 and not log.terminated.any()
    assert np.flatnonzero(log.truncated).tolist() == [99, 199, 249]
    np.testing.assert_array_equal(log.states[1:100], log.next_states[:99])
    policy_rng = np.random.default_rng(0)
    again = gym_log(system, policy, 250, 100, np.random.default_rng(5))
    np.testing.assert_array_equal(again.states, log.states)
    noise = np.abs(log.states[[0, 100, 200]] - np.r_[system.params.model.qpos0, np.zeros(9)])
    assert 0 < noise[:, :9].max() <= 0.1  # the task's own reset noise


def test_d4rl_normalisation_puts_random_at_0_and_expert_at_100() -> None:
    spec = LOCOMOTION['half-cheetah']
    assert spec.normalised(spec.d4rl_random) == pytest.approx(0.0)
    assert spec.normalised(12135.0) == pytest.approx(100.0)
    assert d4rl_score(5, 0, 10) == pytest.approx(50.0)
    assert GYM_TASKS == {'HalfCheetah-v5': 'half-cheetah', 'Hopper-v5': 'hopper',
                         'Walker2d-v5': 'walker2d'}
