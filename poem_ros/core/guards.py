"""
Guards that keep the optimiser where the data is (docs/method.md §9): a low-density penalty.

The mixture is trustworthy only near the logged (s, a); the penalty is the mean softplus of how
far log p(s, π(s)) falls below a floor — the given quantile of the data's own log-density — over
the states the objective is judged on (initial and support states).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from poem_ros.core.dataset import Transitions
from poem_ros.core.model import PoemModel
import torch
from torch import nn

__all__ = ['DensityPenalty', 'density_floor']


def density_floor(model: PoemModel, data: Transitions, quantile: float) -> float:
    """Return the ``quantile`` of log p(s, a) over the logged pairs (standardised input space)."""
    with torch.no_grad():
        logp = model.log_density(torch.as_tensor(data.states), torch.as_tensor(data.actions))
    return float(np.quantile(logp.numpy(), quantile))


@dataclass
class DensityPenalty:
    """weight · mean softplus(floor − log p(s, π(s))) over ``states``."""

    model: PoemModel
    states: torch.Tensor
    floor: float
    weight: float

    def value(self, actor: nn.Module) -> torch.Tensor:
        """Return the penalty, differentiable in the actor's parameters."""
        logp = self.model.log_density(self.states, actor(self.states))
        return self.weight * torch.nn.functional.softplus(self.floor - logp).mean()
