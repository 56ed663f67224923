"""Full-covariance local linear dynamics keep the action's effect the block constraint drops."""

from __future__ import annotations

import numpy as np
from poem_ros.core.local_dynamics import choose_components, fit_local_dynamics
from poem_ros.core.mixture import EMSettings
from poem_ros.envs.generators import generate
from poem_ros.envs.systems import make_system
from poem_ros.learn.objective import state_map_of
from poem_ros.settings import load_setup
import torch


def _data(episodes: int = 20, seed: int = 0):
    cfg = load_setup(None)
    return cfg, generate(cfg, episodes=episodes, steps=100, behavior='random', seed=seed)


def test_the_torque_moves_the_predicted_velocity_as_the_pendulum_does():
    cfg, data = _data()
    system = make_system(cfg)
    dyn = fit_local_dynamics(data, state_map_of(cfg), 10, system.action_low, system.action_high,
                             EMSettings(seed=0, tol=1e-5))
    s = torch.as_tensor(data.states[:200])
    up, _ = dyn.step(s, torch.full((200, 1), 1.0, dtype=torch.float64))
    down, _ = dyn.step(s, torch.full((200, 1), -1.0, dtype=torch.float64))
    slope = ((up[:, 1] - down[:, 1]) / 2.0).numpy()
    truth = 3.0 / (cfg.system.m * cfg.system.l ** 2) * cfg.system.dt
    inside = np.abs(data.states[:200, 1]) < 6.0
    assert abs(float(np.median(slope[inside])) - truth) < 0.02


def test_predictions_clip_actions_to_the_limits():
    cfg, data = _data(episodes=8)
    system = make_system(cfg)
    dyn = fit_local_dynamics(
        data, state_map_of(cfg), 4, system.action_low, system.action_high, EMSettings(seed=0)
    )
    s = torch.as_tensor(data.states[:10])
    at_limit = dyn.step(s, torch.full((10, 1), 2.0, dtype=torch.float64))
    beyond = dyn.step(s, torch.full((10, 1), 9.0, dtype=torch.float64))
    assert torch.equal(at_limit[0], beyond[0]) and torch.equal(at_limit[1], beyond[1])


def test_components_are_chosen_by_held_out_error():
    cfg, data = _data()
    _, held = _data(episodes=5, seed=1)
    system = make_system(cfg)
    sm, em = state_map_of(cfg), EMSettings(seed=0, tol=1e-4)
    k, errors = choose_components(
        data, held, sm, [1, 8, 500], system.action_low, system.action_high, em
    )
    assert set(errors) == {1, 8}  # 500 components are more than 2000 transitions support
    assert k == min(errors, key=errors.__getitem__) == 8
    refit = fit_local_dynamics(data, sm, 8, system.action_low, system.action_high, em)
    assert refit.one_step_error(held) == errors[8]
