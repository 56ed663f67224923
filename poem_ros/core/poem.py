"""
Closed-form value, objective Ĵ and its exact gradient (docs/method.md §6–7, §5e, §9).

P-based integrals: Λ = I − γP, v* = Λ⁻¹r, µ = Λ⁻ᵀε0, Ĵ = ε0ᵀv*, and ∇Ĵ is the gradient of the
surrogate L(θ) = (ε0(θ) + γ µᵀP(θ)) v* with v*, µ held fixed — eq. (4.11) without differentiating
the solve (core/transition.py, behind one protocol). The projected integral differentiates through
its (small) solve with autograd. An ensemble of models gives the pessimistic objective mean −
β·spread of §9.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from poem_ros.core.guards import DensityPenalty
from poem_ros.core.model import PoemModel
from poem_ros.core.transition import TransitionIntegral
import torch
from torch import nn

__all__ = ['FeatureValue', 'Objective', 'SemiGradientObjective', 'EnsembleObjective']


class FeatureValue:
    """
    V̂(s) = ε_θ(s)ᵀv* and Ĵ = ε0ᵀv* for an objective with ``model.policy_features``.

    ``initial_states`` and ``value_vector`` — POEM's mixture features and NOPG's kernel weights
    alike.
    """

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
    """
    Ĵ of one model, one integral and one initial-state set; gradients go into the actor.

    How v* is solved and ∇Ĵ formed is the integral's (one protocol for every rule): P-based rules
    solve Λv = r once and differentiate the held-v/µ surrogate, the projected rule its small solve.
    """

    model: PoemModel
    integral: TransitionIntegral
    initial_states: torch.Tensor
    gamma: float

    def value_vector(self, actor: nn.Module) -> torch.Tensor:
        """v* for the actor (no graph)."""
        with torch.no_grad():
            return self.integral.solve(
                actor, self.model.reward, lambda: self._eps0(actor), self.gamma
            )

    def backward(self, actor: nn.Module, scale: float = 1.0) -> float:
        """Ĵ, and accumulate ``scale``·∇θĴ into the actor's .grad (exact, eq. 4.11)."""
        return self.integral.ascend(
            actor, self.model.reward, lambda: self._eps0(actor), self.gamma, scale
        )


@dataclass
class SemiGradientObjective:
    """
    Ĵ of a base objective, ascended by the semi-gradient of OffPAC/DPG (thesis eq. 3.1).

    The critic Q(s, a) = ε(s, a)ᵀv* of the current policy is held fixed and only the first action
    moves: ∇θ mean_s ε(s, π_θ(s))ᵀ v* over the logged states, the ∇θQ term dropped. What this
    loses against the full gradient is what POEM's closed-form solve buys.
    """

    base: Objective | Any
    states: torch.Tensor

    def value_vector(self, actor: nn.Module) -> torch.Tensor:
        """Return the base objective's v*."""
        return self.base.value_vector(actor)

    def values(self, actor: nn.Module, states: torch.Tensor) -> torch.Tensor:
        """Return the base objective's V̂."""
        return self.base.values(actor, states)

    def evaluate(self, actor: nn.Module) -> float:
        """Return the base objective's Ĵ."""
        return self.base.evaluate(actor)

    def backward(self, actor: nn.Module, scale: float = 1.0) -> float:
        """Ĵ, and accumulate ``scale``·(semi-gradient) into the actor's .grad."""
        v = self.value_vector(actor)
        q = self.base.model.policy_features(self.states, actor) @ v
        (scale * q.mean()).backward()
        with torch.no_grad():
            return float(
                self.base.model.policy_features(self.base.initial_states, actor).mean(0) @ v
            )


@dataclass
class EnsembleObjective:
    """
    Pessimistic Ĵ over several models, mean − β · standard deviation, minus a density penalty.

    docs/method.md §9.
    """

    members: list[Any]
    pessimism: float = 0.0
    penalty: DensityPenalty | None = None

    def _penalty(self, actor: nn.Module, scale: float | None) -> float:
        """Return the density penalty's value; with ``scale``, accumulate −scale·∇penalty too."""
        if self.penalty is None:
            return 0.0
        if scale is None:
            with torch.no_grad():
                return float(self.penalty.value(actor))
        pen = self.penalty.value(actor)
        (-scale * pen).backward()
        return float(pen.detach())

    def state_dict(self) -> dict[str, Any]:
        """Return what the members learn as the actor is optimised (a critic), by member."""
        return {str(i): m.state_dict() for i, m in enumerate(self.members)
                if hasattr(m, 'state_dict')}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restore :meth:`state_dict`'s tensors into the members."""
        for i, m in enumerate(self.members):
            if str(i) in state:
                m.load_state_dict(state[str(i)])

    def evaluate(self, actor: nn.Module) -> tuple[float, list[float]]:
        """Return the combined objective and each member's Ĵ."""
        js = [m.evaluate(actor) for m in self.members]
        return self._combine(js) - self._penalty(actor, None), js

    def _combine(self, js: list[float]) -> float:
        """Return mean − β std."""
        t = torch.tensor(js, dtype=torch.float64)
        spread = float(t.std(unbiased=False)) if len(js) > 1 else 0.0
        return float(t.mean()) - self.pessimism * spread

    def backward(self, actor: nn.Module, scale: float = 1.0) -> tuple[float, list[float]]:
        """
        Return the combined objective.

        Accumulates scale·∇ of it from one exact gradient per member.
        """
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
        coefs = [
            1.0 / n
            - self.pessimism * ((j - float(t.mean())) / (n * spread) if spread > 0 else 0.0)
            for j in js
        ]
        for i, p in enumerate(params):
            g = scale * sum(c * member[i] for c, member in zip(coefs, grads))
            p.grad = g if held[i] is None else held[i] + g
        return self._combine(js) - self._penalty(actor, scale), js
