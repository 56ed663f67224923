"""
The scripted expert of a MuJoCo model, and the LQR references of the quadratic task.

LQR about a rest state (qpos0 for the inverted double pendulum's balance, system.reward_target
with the task's Q and R for the quadratic task), from finite differences of the model's own step.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
from poem_ros.errors import ConfigError
from scipy.linalg import solve_discrete_are

if TYPE_CHECKING:
    from poem_ros.envs.base import Policy, System

__all__ = ['linearise', 'lqr_balance', 'task_lqr', 'lqr_policy', 'lqr_gain', 'holding_action',
           'rest_state']


def rest_state(system: System, target: np.ndarray | None = None) -> np.ndarray:
    """Return the target state (positions of ``target``, or qpos0) at zero velocity."""
    n = len(system.joints)
    if target is None:
        return np.concatenate([system.params.model.qpos0[system.params.qpos_at], np.zeros(n)])
    return np.concatenate([np.asarray(target, np.float64)[:n], np.zeros(n)])


def linearise(system: System, x0: np.ndarray | None = None, u0: np.ndarray | None = None,
              eps: float = 1e-6) -> tuple[np.ndarray, np.ndarray]:
    """
    Return (A, B) of one control step about (x0, u0) (default: qpos0 at rest, zero control).

    By central differences of the system's own step (``mjd_transitionFD`` refuses the RK4
    integrator that gymnasium's models use).
    """
    ds, da = system.state_dim, system.action_dim
    x0 = rest_state(system) if x0 is None else np.asarray(x0, np.float64)
    u0 = np.zeros(da) if u0 is None else np.asarray(u0, np.float64)
    dx, du = eps * np.eye(ds), eps * np.eye(da)
    states = np.vstack([x0 + dx, x0 - dx, np.repeat(x0[None], 2 * da, axis=0)])
    actions = np.vstack([np.repeat(u0[None], 2 * ds, axis=0), u0 + du, u0 - du])
    nxt = system.step(states, actions)[0]
    a = (nxt[:ds] - nxt[ds:2 * ds]).T / (2 * eps)
    b = (nxt[2 * ds:2 * ds + da] - nxt[2 * ds + da:]).T / (2 * eps)
    return a, b


def holding_action(system: System, x0: np.ndarray, iterations: int = 10) -> np.ndarray:
    """Return the command that holds the model at x0 against gravity (least squares, in limits)."""
    u = np.zeros(system.action_dim)
    for _ in range(iterations):
        _, b = linearise(system, x0, u)
        gap = system.step(x0[None], u[None])[0][0] - x0
        u = system.clip_actions(u - np.linalg.lstsq(b, gap, rcond=None)[0])[0]
    return u


def lqr_gain(system: System, x0: np.ndarray, u0: np.ndarray, q: np.ndarray,
             r: np.ndarray) -> np.ndarray:
    """
    Return the discrete LQR gain K of the model linearised about (x0, u0).

    A ConfigError naming the joints no actuator moves where the Riccati equation has no
    solution.
    """
    a, b = linearise(system, x0, u0)
    try:
        p_ = solve_discrete_are(a, b, q, r)
    except (np.linalg.LinAlgError, ValueError):
        n = len(system.joints)
        idle = [system.joints[j] for j in range(n) if np.abs(b[n + j]).max() < 1e-9]
        why = (f'joints {idle} are moved by no actuator: leave them out of system.joints'
               if idle else 'the linearised model is not stabilisable')
        raise ConfigError(
            f'the LQR expert of {system.params.path} has no solution about its target: {why}'
        ) from None
    return np.linalg.solve(r + b.T @ p_ @ b, b.T @ p_ @ a)


def lqr_policy(system: System, x0: np.ndarray, q: np.ndarray, r: np.ndarray,
               hold: bool = True) -> Policy:
    """Return u = clip(u0 − K (x − x0)), u0 the command that holds x0 (``hold``) or zero."""
    u0 = holding_action(system, x0) if hold else np.zeros(system.action_dim)
    gain = lqr_gain(system, x0, u0, q, r)

    def policy(states: np.ndarray) -> np.ndarray:
        """Return the LQR action of every row, within the actuator limits."""
        x = np.asarray(states, np.float64).reshape(-1, system.state_dim)
        return system.clip_actions(u0 - (x - x0) @ gain.T)
    return policy


def task_lqr(system: System, action_cost_scale: float = 1.0) -> Policy:
    """
    Return the LQR of the quadratic task: its Q and R, about its reward_target at rest.

    ``action_cost_scale`` multiplies R (the reference takes the best of several).
    """
    task = system.params.quadratic
    q = np.diag(task.state_weights)
    r = action_cost_scale * np.diag(task.action_weights)
    return lqr_policy(system, rest_state(system, task.target), q, r)


def lqr_balance(system: System, position_cost: float = 1.0, velocity_cost: float = 0.1,
                action_cost: float = 1.0) -> Policy:
    """Return the LQR balance about qpos0 at rest (the inverted double pendulum's expert)."""
    n = len(system.joints)
    q = np.diag(np.r_[np.full(n, position_cost), np.full(n, velocity_cost)])
    return lqr_policy(system, rest_state(system), q, action_cost * np.eye(system.action_dim),
                      hold=False)
