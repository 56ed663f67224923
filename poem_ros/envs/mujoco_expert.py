"""
The scripted expert of a MuJoCo model.

LQR balance about its qpos0, from MuJoCo's own linearisation.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
from scipy.linalg import solve_discrete_are

if TYPE_CHECKING:
    from poem_ros.envs.mujoco_system import MujocoSystem
    from poem_ros.envs.pendulum import Policy

__all__ = ['linearise', 'lqr_balance']


def linearise(system: MujocoSystem, eps: float = 1e-6) -> tuple[np.ndarray, np.ndarray]:
    """
    Return (A, B) of one control step about qpos0 at rest with zero control.

    By central differences of the system's own step (``mjd_transitionFD`` refuses the RK4
    integrator that gymnasium's models use).
    """
    ds, da = system.state_dim, system.action_dim
    x0 = np.concatenate(
        [system.params.model.qpos0[system.params.qpos_at], np.zeros(len(system.joints))]
    )
    dx, du = eps * np.eye(ds), eps * np.eye(da)
    states = np.vstack([x0 + dx, x0 - dx, np.repeat(x0[None], 2 * da, axis=0)])
    actions = np.vstack([np.zeros((2 * ds, da)), du, -du])
    nxt = system.step(states, actions)[0]
    a = (nxt[:ds] - nxt[ds:2 * ds]).T / (2 * eps)
    b = (nxt[2 * ds:2 * ds + da] - nxt[2 * ds + da:]).T / (2 * eps)
    return a, b


def lqr_balance(system: MujocoSystem, position_cost: float = 1.0, velocity_cost: float = 0.1,
                action_cost: float = 1.0) -> Policy:
    """
    Return u = clip(-K (x - x0)) with K the discrete LQR gain of :func:`linearise`.

    x0: qpos0 at rest.
    """
    a, b = linearise(system)
    n = len(system.joints)
    q = np.diag(np.r_[np.full(n, position_cost), np.full(n, velocity_cost)])
    r = action_cost * np.eye(b.shape[1])
    p_ = solve_discrete_are(a, b, q, r)
    gain = np.linalg.solve(r + b.T @ p_ @ b, b.T @ p_ @ a)
    x0 = np.concatenate([system.params.model.qpos0[system.params.qpos_at], np.zeros(n)])

    def policy(states: np.ndarray) -> np.ndarray:
        """Return the LQR action of every row, within the actuator limits."""
        x = np.asarray(states, np.float64).reshape(-1, system.state_dim)
        return system.clip_actions(-(x - x0) @ gain.T)
    return policy
