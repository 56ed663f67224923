"""A small LQR problem shared by the core tests: config, data, one model's Ĵ and fresh actors."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
from poem_ros.core.model import fit_model
from poem_ros.core.poem import Objective
from poem_ros.envs.generators import generate
from poem_ros.envs.systems import make_system
from poem_ros.learn.objective import make_actor, member_objective, state_map_of
from poem_ros.settings import load_setup
from torch import nn

LQR: dict[str, Any] = {
    'system': {'name': 'lqr'},
    'gamma': 0.5,
    'behavior': {'kind': 'noisy-linear'},
    'initial_state': {'kind': 'uniform'},
    'data': {'initial_low': [-1.0, -1.0], 'initial_high': [1.0, 1.0]},
    'policy': {'kind': 'linear'},
}


def tiny_lqr(
    overrides: dict[str, Any], episodes: int, support: int
) -> tuple[Objective, Callable[[], nn.Module]]:
    """
    Return Ĵ of a model fitted to small LQR data, and an actor factory.

    ``episodes`` × 10 noisy-linear steps from 16 seeded start states.
    """
    cfg = load_setup(None, overrides={**LQR, **overrides})
    data = generate(cfg, episodes=episodes, steps=10, seed=0)
    sm = state_map_of(cfg)
    system = make_system(cfg)
    model, _ = fit_model(
        data, sm, cfg.gamma, cfg.mixture, system.action_low, system.action_high, 0, cfg.qvalue
    )
    s0 = np.random.default_rng(1).uniform(-1, 1, (16, 2))
    obj = member_objective(cfg.transition, cfg.gamma, model, s0, data.states[:support], 0)
    return obj, lambda: make_actor(system, cfg.policy, cfg.behavior.gain, sm, data, 0)[0]
