"""A small LQR problem shared by the core tests: config, data, one model's Ĵ and fresh actors."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
from torch import nn

from poem_ros.config import load_config
from poem_ros.core.model import fit_model
from poem_ros.core.poem import Objective
from poem_ros.envs.generators import generate
from poem_ros.pipeline import action_limits, make_actor, model_settings, objective_for, state_map_for

LQR: dict[str, Any] = {'system': {'name': 'lqr'}, 'gamma': 0.5, 'behavior': {'kind': 'noisy-linear'},
                       'initial_state': {'kind': 'uniform'},
                       'data': {'initial_low': [-1.0, -1.0], 'initial_high': [1.0, 1.0]},
                       'policy': {'kind': 'linear'}}


def tiny_lqr(overrides: dict[str, Any], episodes: int, support: int) -> tuple[Objective, Callable[[], nn.Module]]:
    """Ĵ of a model fitted to ``episodes`` × 10 noisy-linear steps (16 seeded start states) and an actor factory."""
    cfg = load_config(None, overrides={**LQR, **overrides})
    data = generate(cfg, episodes=episodes, steps=10, seed=0)
    sm = state_map_for(cfg)
    low, high = action_limits(cfg)
    model, _ = fit_model(data, sm, cfg['gamma'], model_settings(cfg), low, high, 0)
    s0 = np.random.default_rng(1).uniform(-1, 1, (16, 2))
    obj = objective_for(cfg, model, s0, data.states[:support], 0)
    return obj, lambda: make_actor(cfg, sm, data, 0)[0]
