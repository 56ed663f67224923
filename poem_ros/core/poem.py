"""Closed-form value, objective Ĵ and its exact gradient (POEM.md §6–7, §5e, §9).

P-based integrals: Λ = I − γP, v* = Λ⁻¹r, µ = Λ⁻ᵀε0, Ĵ = ε0ᵀv*, and ∇Ĵ is the gradient of the
surrogate L(θ) = (ε0(θ) + γ µᵀP(θ)) v* with v*, µ held fixed — eq. (4.11) without differentiating
the solve. The projected integral differentiates through its (small) solve with autograd.
An ensemble of models gives the pessimistic objective mean − β·spread of §9.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import torch
from torch import nn

from poem_ros.core.guards import DensityPenalty
from poem_ros.core.model import PoemModel
from poem_ros.core.transition import BlockIntegral, ProjectedIntegral, TaylorIntegral

__all__ = ['FeatureValue', 'Objective', 'SemiGradientObjective', 'EnsembleObjective', 'SingularSystemError', 'solve_value']


class SingularSystemError(RuntimeError):
    """The Bellman system of the current policy cannot be solved (Λ singular or non-finite)."""


def solve_value(p: torch.Tensor, r: torch.Tensor, eps0: torch.Tensor, gamma: float) -> tuple[torch.Tensor, torch.Tensor]:
    """v* = Λ⁻¹ r and µ = Λ⁻ᵀ ε0 for Λ = I − γP, with one LU factorisation."""
    lam = torch.eye(p.shape[0], dtype=p.dtype) - gamma * p
    lu, piv = torch.linalg.lu_factor(lam)
    v = torch.linalg.lu_solve(lu, piv, r.unsqueeze(1)).squeeze(1)
    mu = torch.linalg.lu_solve(lu, piv, eps0.unsqueeze(1), adjoint=True).squeeze(1)
    if not (torch.isfinite(v).all() and torch.isfinite(mu).all()):
        raise SingularSystemError('the Bellman system I − γP is singular for this policy')
    return v, mu


class FeatureValue:
    """V̂(s) = ε_θ(s)ᵀv* and Ĵ = ε0ᵀv* for an objective with ``model.policy_features``,
    ``initial_states`` and ``value_vector`` — POEM's mixture features and NOPG's kernel weights alike."""

    model: Any
    initial_states: torch.Tensor

    def value_vector(self, actor: nn.Module) -> torch.Tensor:
        """v* of the actor (no graph)."""
        raise NotImplementedError

    def _eps0(self, actor: nn.Module) -> torch.Tensor:
        """ε0 = mean of ε_θ over the initial states."""
        return self.model.policy_features(self.initial_states, actor).mean(0)

    def values(self, actor: nn.Module, states: torch.Tensor) -> torch.Tensor:
        """V̂(s) = ε_θ(s)ᵀ v* at raw states."""
        v = self.value_vector(actor)
        with torch.no_grad():
            return self.model.policy_features(states, actor) @ v

    def evaluate(self, actor: nn.Module) -> float:
        """Ĵ without gradients."""
        v = self.value_vector(actor)
        with torch.no_grad():
            return float(self._eps0(actor) @ v)


@dataclass
class Objective(FeatureValue):
    """Ĵ of one model, one integral and one initial-state set; gradients go into the actor."""

    model: PoemModel
    integral: BlockIntegral | TaylorIntegral | ProjectedIntegral
    initial_states: torch.Tensor
    gamma: float
    projection_ridge: float = 1e-6

    def _projected_value(self, actor: nn.Module) -> torch.Tensor:
        """v of the projected Bellman equation Φᵀ(Φ − γΦ′)v = ΦᵀΦ r, differentiable."""
        assert isinstance(self.integral, ProjectedIntegral)
        phi, phin = self.integral.matrices(actor)
        gram = phi.T @ phi
        lhs = gram - self.gamma * (phi.T @ phin)
        lhs = lhs + self.projection_ridge * phi.shape[0] * torch.eye(lhs.shape[0], dtype=lhs.dtype)
        v = torch.linalg.solve(lhs, gram @ self.model.reward)
        if not torch.isfinite(v).all():
            raise SingularSystemError('the projected Bellman system is singular for this policy')
        return v

    def value_vector(self, actor: nn.Module) -> torch.Tensor:
        """v* for the actor (no graph)."""
        with torch.no_grad():
            if isinstance(self.integral, ProjectedIntegral):
                return self._projected_value(actor)
            p = self.integral.p_matrix(actor)
            v, _ = solve_value(p, self.model.reward, self._eps0(actor), self.gamma)
            return v

    def backward(self, actor: nn.Module, scale: float = 1.0) -> float:
        """Ĵ, and accumulate ``scale``·∇θĴ into the actor's .grad (exact, eq. 4.11)."""
        if isinstance(self.integral, ProjectedIntegral):
            j = self._eps0(actor) @ self._projected_value(actor)
            (scale * j).backward()
            return float(j.detach())
        integral = self.integral
        nodes = integral.nodes() if isinstance(integral, BlockIntegral) else None
        if nodes is None or len(integral.chunks(nodes[0])) == 1:
            p = integral.p_matrix(actor, nodes)
            eps0 = self._eps0(actor)
            v, mu = solve_value(p.detach(), self.model.reward, eps0.detach(), self.gamma)
            (scale * (eps0 @ v + self.gamma * (mu @ (p @ v)))).backward()
            return float(eps0.detach() @ v)
        with torch.no_grad():
            p = integral.p_matrix(actor, nodes)
            eps0 = self._eps0(actor)
            v, mu = solve_value(p, self.model.reward, eps0, self.gamma)
        (scale * (self._eps0(actor) @ v)).backward()
        raw, w = nodes
        for comps in integral.chunks(raw):
            rows = integral.rows(actor, raw, w, comps)
            (scale * self.gamma * (mu[:integral.model.k][comps] @ (rows @ v))).backward()
        return float(eps0 @ v)


@dataclass
class SemiGradientObjective:
    """Ĵ of a base objective, ascended by the semi-gradient of OffPAC/DPG (thesis eq. 3.1).

    The critic Q(s, a) = ε(s, a)ᵀv* of the current policy is held fixed and only the first action
    moves: ∇θ mean_s ε(s, π_θ(s))ᵀ v* over the logged states, the ∇θQ term dropped. What this
    loses against the full gradient is what POEM's closed-form solve buys.
    """

    base: Objective | Any
    states: torch.Tensor

    def value_vector(self, actor: nn.Module) -> torch.Tensor:
        """The base objective's v*."""
        return self.base.value_vector(actor)

    def values(self, actor: nn.Module, states: torch.Tensor) -> torch.Tensor:
        """The base objective's V̂."""
        return self.base.values(actor, states)

    def evaluate(self, actor: nn.Module) -> float:
        """The base objective's Ĵ."""
        return self.base.evaluate(actor)

    def backward(self, actor: nn.Module, scale: float = 1.0) -> float:
        """Ĵ, and accumulate ``scale``·(semi-gradient) into the actor's .grad."""
        v = self.value_vector(actor)
        q = self.base.model.policy_features(self.states, actor) @ v
        (scale * q.mean()).backward()
        with torch.no_grad():
            return float(self.base.model.policy_features(self.base.initial_states, actor).mean(0) @ v)


@dataclass
class EnsembleObjective:
    """Pessimistic Ĵ over several models, mean − β · standard deviation, minus a density penalty (§9)."""

    members: list[Any]
    pessimism: float = 0.0
    penalty: DensityPenalty | None = None

    def _penalty(self, actor: nn.Module, scale: float | None) -> float:
        """The density penalty's value; with ``scale``, accumulate −scale·∇penalty too."""
        if self.penalty is None:
            return 0.0
        if scale is None:
            with torch.no_grad():
                return float(self.penalty.value(actor))
        pen = self.penalty.value(actor)
        (-scale * pen).backward()
        return float(pen.detach())

    def evaluate(self, actor: nn.Module) -> tuple[float, list[float]]:
        """Combined objective and each member's Ĵ."""
        js = [m.evaluate(actor) for m in self.members]
        return self._combine(js) - self._penalty(actor, None), js

    def _combine(self, js: list[float]) -> float:
        """mean − β std."""
        t = torch.tensor(js, dtype=torch.float64)
        spread = float(t.std(unbiased=False)) if len(js) > 1 else 0.0
        return float(t.mean()) - self.pessimism * spread

    def backward(self, actor: nn.Module, scale: float = 1.0) -> tuple[float, list[float]]:
        """Combined objective; accumulates scale·∇ of it from one exact gradient per member."""
        n = len(self.members)
        if n == 1 or self.pessimism == 0.0:
            js = [m.backward(actor, scale / n) for m in self.members]
            return self._combine(js) - self._penalty(actor, scale), js
        params = [p for p in actor.parameters() if p.requires_grad]
        held = [p.grad for p in params]
        js, grads = [], []
        for m in self.members:
            for p in params:
                p.grad = None
            js.append(m.backward(actor, 1.0))
            grads.append([torch.zeros_like(p) if p.grad is None else p.grad for p in params])
        t = torch.tensor(js, dtype=torch.float64)
        spread = float(t.std(unbiased=False))
        coefs = [1.0 / n - self.pessimism * ((j - float(t.mean())) / (n * spread) if spread > 0 else 0.0) for j in js]
        for i, p in enumerate(params):
            g = scale * sum(c * member[i] for c, member in zip(coefs, grads))
            p.grad = g if held[i] is None else held[i] + g
        return self._combine(js) - self._penalty(actor, scale), js
