"""
Discrete-time LQR x' = Ax + Bu, r = -(xᵀQx + uᵀRu), with closed-form values and gradients.

For a linear policy u = Kx the value is V(x) = -xᵀPx, the expected return J(K) = -tr(P Σ) with
Σ = E[x0 x0ᵀ], and its gradient is exact — the ground truth POEM's estimates are judged against.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Callable, TYPE_CHECKING

import numpy as np
from poem_ros.errors import UnstableGainError
import scipy.linalg

if TYPE_CHECKING:
    from poem_ros.envs.settings import SystemSettings

__all__ = ['LQRParams', 'InitialStates', 'lqr_step', 'closed_loop',
           'spectral_radius', 'policy_value_matrix', 'discounted_state_covariance',
           'expected_return', 'expected_return_gradient', 'optimal_gain', 'thesis_params',
           'THESIS_GAMMA', 'linear_gain_of', 'rollout_values', 'rollout_horizon']

THESIS_GAMMA = 0.5


def _matrix(values: Any, rows: int, cols: int) -> np.ndarray:
    """Return a row-major list (or array) as a (rows, cols) float64 matrix."""
    return np.asarray(values, dtype=np.float64).reshape(rows, cols)


@dataclass(frozen=True)
class LQRParams:
    """System matrices: A (ds, ds), B (ds, da), Q (ds, ds), R (da, da)."""

    A: np.ndarray
    B: np.ndarray
    Q: np.ndarray
    R: np.ndarray

    def __post_init__(self) -> None:
        """Coerce to float64 and check the shapes agree, so later algebra can trust them."""
        A, B = np.atleast_2d(np.asarray(self.A, np.float64)), np.atleast_2d(
            np.asarray(self.B, np.float64)
        )
        Q, R = np.atleast_2d(np.asarray(self.Q, np.float64)), np.atleast_2d(
            np.asarray(self.R, np.float64)
        )
        ds, da = A.shape[0], B.shape[1]
        if (
            A.shape != (ds, ds)
            or B.shape != (ds, da)
            or Q.shape != (ds, ds)
            or R.shape != (da, da)
        ):
            raise ValueError(
                f'inconsistent LQR shapes A{A.shape} B{B.shape} Q{Q.shape} R{R.shape}'
            )
        for name, value in (('A', A), ('B', B), ('Q', Q), ('R', R)):
            object.__setattr__(self, name, value)

    @property
    def state_dim(self) -> int:
        """Dimension of x."""
        return int(self.A.shape[0])

    @property
    def action_dim(self) -> int:
        """Dimension of u."""
        return int(self.B.shape[1])

    @staticmethod
    def from_config(s: SystemSettings) -> LQRParams:
        """Read the row-major A, B, Q, R of the ``system`` section, its state and action dims."""
        ds, da = int(s.state_dim), int(s.action_dim)
        return LQRParams(_matrix(s.A, ds, ds), _matrix(s.B, ds, da),
                         _matrix(s.Q, ds, ds), _matrix(s.R, da, da))


def thesis_params() -> LQRParams:
    """
    Return the thesis's system: A = diag(1.2, 1.1), B = I, Q = diag(0.4, 0.8), R = I.

    With γ = 0.5.
    """
    return LQRParams(np.diag([1.2, 1.1]), np.eye(2), np.diag([0.4, 0.8]), np.eye(2))


@dataclass(frozen=True)
class InitialStates:
    """
    The start distribution µ0.

    ``kind`` 'fixed' (uniform over ``points`` (m, ds)) or 'uniform' box.
    """

    kind: str
    points: np.ndarray | None = None
    low: np.ndarray | None = None
    high: np.ndarray | None = None

    def __post_init__(self) -> None:
        """Coerce arrays and check the kind has what it needs."""
        if self.kind == 'fixed':
            if self.points is None:
                raise ValueError("InitialStates kind 'fixed' needs points")
            object.__setattr__(self, 'points', np.atleast_2d(np.asarray(self.points, np.float64)))
        elif self.kind == 'uniform':
            if self.low is None or self.high is None:
                raise ValueError("InitialStates kind 'uniform' needs low and high")
            low = np.asarray(self.low, np.float64).reshape(-1)
            high = np.asarray(self.high, np.float64).reshape(-1)
            if low.shape != high.shape or np.any(high < low):
                raise ValueError('InitialStates low and high must match in size with low <= high')
            object.__setattr__(self, 'low', low)
            object.__setattr__(self, 'high', high)
        else:
            raise ValueError(f"InitialStates kind must be 'fixed' or 'uniform', got {self.kind!r}")

    @property
    def state_dim(self) -> int:
        """Dimension of a start state."""
        return int(self.points.shape[1] if self.kind == 'fixed' else self.low.shape[0])

    def second_moment(self) -> np.ndarray:
        """Σ = E[x0 x0ᵀ] (ds, ds), all the closed-form return needs of µ0."""
        if self.kind == 'fixed':
            return self.points.T @ self.points / self.points.shape[0]
        mean = (self.low + self.high) / 2.0
        return np.diag((self.high - self.low) ** 2 / 12.0) + np.outer(mean, mean)

    def sample(self, rng: np.random.Generator, n: int) -> np.ndarray:
        """
        Draw n start states (n, ds) from µ0.

        fixed: points chosen uniformly with replacement.
        """
        if self.kind == 'fixed':
            return self.points[rng.integers(self.points.shape[0], size=n)].copy()
        return rng.uniform(self.low, self.high, size=(n, self.low.shape[0]))


def lqr_step(params: LQRParams, x: np.ndarray, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """One unclipped step for a batch: (x' = Ax + Bu (n, ds), r = -(xᵀQx + uᵀRu) (n,))."""
    xs = np.asarray(x, dtype=np.float64).reshape(-1, params.state_dim)
    us = np.asarray(u, dtype=np.float64).reshape(xs.shape[0], params.action_dim)
    reward = -(
        np.einsum('ni,ij,nj->n', xs, params.Q, xs) + np.einsum('ni,ij,nj->n', us, params.R, us)
    )
    return xs @ params.A.T + us @ params.B.T, reward


def closed_loop(params: LQRParams, K: np.ndarray) -> np.ndarray:
    """Return a + BK for the policy u = Kx."""
    return params.A + params.B @ np.asarray(K, dtype=np.float64).reshape(
        params.action_dim, params.state_dim
    )


def spectral_radius(M: np.ndarray) -> float:
    """Largest eigenvalue modulus."""
    return float(np.max(np.abs(np.linalg.eigvals(M))))


def _stable_closed_loop(params: LQRParams, K: np.ndarray, gamma: float) -> np.ndarray:
    """sqrt(γ)(A + BK), or UnstableGainError when its spectral radius is at least one."""
    scaled = np.sqrt(gamma) * closed_loop(params, K)
    rho = spectral_radius(scaled)
    if rho >= 1.0:
        raise UnstableGainError(
            f'sqrt(gamma)*rho(A+BK) = {rho:.6g} >= 1: the discounted value is infinite'
        )
    return scaled


def policy_value_matrix(params: LQRParams, K: np.ndarray, gamma: float) -> np.ndarray:
    """P with V(x) = -xᵀPx for u = Kx: P = Q + KᵀRK + γ(A+BK)ᵀP(A+BK)."""
    Kx = np.asarray(K, dtype=np.float64).reshape(params.action_dim, params.state_dim)
    scaled = _stable_closed_loop(params, Kx, gamma)
    P = scipy.linalg.solve_discrete_lyapunov(scaled.T, params.Q + Kx.T @ params.R @ Kx)
    return (P + P.T) / 2.0


def discounted_state_covariance(params: LQRParams, K: np.ndarray, gamma: float,
                                sigma: np.ndarray) -> np.ndarray:
    """
    X = Σ_t γ^t E[x_t x_tᵀ] = Σ + γ(A+BK) X (A+BK)ᵀ.

    The weight of each state in the gradient.
    """
    scaled = _stable_closed_loop(params, K, gamma)
    X = scipy.linalg.solve_discrete_lyapunov(scaled, np.asarray(sigma, dtype=np.float64))
    return (X + X.T) / 2.0


def expected_return(params: LQRParams, K: np.ndarray, gamma: float, init: InitialStates) -> float:
    """J(K) = E_µ0[V(x0)] = -tr(P Σ), the discounted expected return of u = Kx."""
    P = policy_value_matrix(params, K, gamma)
    return float(-np.trace(P @ init.second_moment()))


def expected_return_gradient(params: LQRParams, K: np.ndarray, gamma: float,
                             init: InitialStates) -> np.ndarray:
    """
    dJ/dK = -2 (RK + γBᵀP(A+BK)) X, same shape (da, ds) as K.

    With X the discounted covariance.
    """
    Kx = np.asarray(K, dtype=np.float64).reshape(params.action_dim, params.state_dim)
    P = policy_value_matrix(params, Kx, gamma)
    X = discounted_state_covariance(params, Kx, gamma, init.second_moment())
    Acl = closed_loop(params, Kx)
    return -2.0 * (params.R @ Kx + gamma * params.B.T @ P @ Acl) @ X


def optimal_gain(params: LQRParams, gamma: float) -> tuple[np.ndarray, np.ndarray]:
    """(K*, P*) of the discounted problem, from the Riccati equation of (sqrt(γ)A, sqrt(γ)B)."""
    root = np.sqrt(gamma)
    P = scipy.linalg.solve_discrete_are(root * params.A, root * params.B, params.Q, params.R)
    P = (P + P.T) / 2.0
    BtP = params.B.T @ P
    K = -np.linalg.solve(params.R + gamma * BtP @ params.B, gamma * BtP @ params.A)
    return K, P


def linear_gain_of(
    policy: Callable[[np.ndarray], np.ndarray], state_dim: int
) -> np.ndarray | None:
    """K if the policy is exactly linear (checked on random states), else None."""
    rng = np.random.default_rng(0)
    x = rng.normal(size=(16, state_dim))
    k = policy(np.eye(state_dim)).T
    return k if np.allclose(policy(x), x @ k.T, rtol=1e-9, atol=1e-12) else None


def rollout_horizon(gamma: float) -> int:
    """Return the steps of a discounted rollout: to the step where γ^T < 1e-10."""
    return int(np.ceil(np.log(1e-10) / np.log(max(gamma, 1e-3)))) if gamma > 0 else 1


def rollout_values(
    params: LQRParams, policy: Callable[[np.ndarray], np.ndarray], states: np.ndarray, gamma: float
) -> np.ndarray:
    """
    Discounted return from each state under any policy over :func:`rollout_horizon` steps.

    All −inf once a state diverges.
    """
    x = np.asarray(states, dtype=np.float64)
    total, disc = np.zeros(len(x)), 1.0
    for _ in range(rollout_horizon(gamma)):
        x, r = lqr_step(params, x, policy(x))
        total += disc * r
        disc *= gamma
        if not np.all(np.isfinite(x)):
            return np.full(len(total), float('-inf'))
    return total
