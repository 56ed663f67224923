"""The behaviours that make logged data: every kind gives actions of the system's shape."""

from __future__ import annotations

import numpy as np
from poem_ros.envs.behaviours import behaviour_policy
from poem_ros.envs.systems import make_system
from poem_ros.settings import load_setup
import pytest

LQR_CFG = {'system': {'name': 'lqr'}, 'gamma': 0.5, 'behavior': {'kind': 'noisy-linear'},
           'initial_state': {'kind': 'uniform', 'low': [-2.0, -2.0], 'high': [2.0, 2.0]}}


def test_behaviour_kinds():
    """Every behaviour kind gives (n, da) actions; energy is pendulum-only."""
    rng = np.random.default_rng(0)
    cfg = load_setup(overrides=LQR_CFG)
    system = make_system(cfg)
    x = np.ones((3, 2))
    np.testing.assert_array_equal(
        behaviour_policy(cfg.behavior, system, rng, kind='zero')(x), np.zeros((3, 2))
    )
    assert behaviour_policy(cfg.behavior, system, rng, kind='random')(x).shape == (3, 2)
    with pytest.raises(ValueError, match='pendulum'):
        behaviour_policy(cfg.behavior, system, rng, kind='energy')
    pend = load_setup()
    energy = behaviour_policy(pend.behavior, make_system(pend), rng, kind='energy')
    u = energy(np.array([[np.pi, 0.0]]))
    assert u.shape == (1, 1) and abs(u[0, 0]) == 2.0
