"""The closed-form Bellman solve of docs/method.md §6: v* = Λ⁻¹r and µ = Λ⁻ᵀε0 for Λ = I − γP."""

from __future__ import annotations

from poem_ros.errors import SingularSystemError
import torch

__all__ = ['solve_value']


def solve_value(
    p: torch.Tensor, r: torch.Tensor, eps0: torch.Tensor, gamma: float
) -> tuple[torch.Tensor, torch.Tensor]:
    """v* = Λ⁻¹ r and µ = Λ⁻ᵀ ε0 for Λ = I − γP, with one LU factorisation."""
    lam = torch.eye(p.shape[0], dtype=p.dtype) - gamma * p
    lu, piv = torch.linalg.lu_factor(lam)
    v = torch.linalg.lu_solve(lu, piv, r.unsqueeze(1)).squeeze(1)
    mu = torch.linalg.lu_solve(lu, piv, eps0.unsqueeze(1), adjoint=True).squeeze(1)
    if not (torch.isfinite(v).all() and torch.isfinite(mu).all()):
        raise SingularSystemError('the Bellman system I − γP is singular for this policy')
    return v, mu
