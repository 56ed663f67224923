"""Simulated systems of the thesis (Pendulum-v1, LQR) and the synthetic data generated from them."""

from __future__ import annotations

from poem_ros.envs.generators import (generate, noisy_linear_episodes, pendulum_grid, policy_episodes,
                                      random_episodes)
from poem_ros.envs.lqr import (InitialStates, LQRParams, UnstableGainError, expected_return,
                               expected_return_gradient, lqr_step, optimal_gain, policy_value_matrix)
from poem_ros.envs.pendulum import (PendulumParams, energy_swingup_policy, gym_mean_return,
                                    hanging_down_return, pendulum_reward, pendulum_step, rollout,
                                    wrap_angle)
from poem_ros.envs.systems import System, behaviour_policy, make_system

__all__ = ['generate', 'noisy_linear_episodes', 'pendulum_grid', 'policy_episodes', 'random_episodes',
           'InitialStates', 'LQRParams', 'UnstableGainError', 'expected_return',
           'expected_return_gradient', 'lqr_step', 'optimal_gain', 'policy_value_matrix',
           'PendulumParams', 'energy_swingup_policy', 'gym_mean_return', 'hanging_down_return',
           'pendulum_reward', 'pendulum_step', 'rollout', 'wrap_angle', 'System', 'behaviour_policy',
           'make_system']
