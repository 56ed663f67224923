"""
State representations for the mixture: raw physical states to a space without seams.

The pendulum hangs down at θ = ±π, exactly where atan2 wraps; the mixture therefore models
(cos θ, sin θ, θ̇) while the actor and every file keep raw (θ, θ̇). The inverse map is what turns
a next-state sample of the mixture back into a raw state for the policy.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

__all__ = ['StateMap', 'Standardizer']


@dataclass(frozen=True)
class StateMap:
    """Raw state (…, ds) → model state (…, dm): each index in ``angles`` becomes (cos, sin)."""

    state_dim: int
    angles: tuple[int, ...] = ()

    @property
    def model_dim(self) -> int:
        """Dimension of the model state."""
        return self.state_dim + len(self.angles)

    def forward(self, raw: torch.Tensor) -> torch.Tensor:
        """Raw physical states to the model representation."""
        if not self.angles:
            return raw
        cols = []
        for j in range(self.state_dim):
            if j in self.angles:
                cols += [torch.cos(raw[..., j]), torch.sin(raw[..., j])]
            else:
                cols.append(raw[..., j])
        return torch.stack(cols, dim=-1)

    def inverse(self, model: torch.Tensor) -> torch.Tensor:
        """Model states (possibly off the circle, e.g. Gaussian samples) back to raw states."""
        if not self.angles:
            return model
        cols, j = [], 0
        for i in range(self.state_dim):
            if i in self.angles:
                cols.append(torch.atan2(model[..., j + 1], model[..., j]))
                j += 2
            else:
                cols.append(model[..., j])
                j += 1
        return torch.stack(cols, dim=-1)

    def to_dict(self) -> dict[str, object]:
        """JSON-able form."""
        return {'state_dim': self.state_dim, 'angles': list(self.angles)}


class Standardizer(torch.nn.Module):
    """
    Affine z-score map per column.

    Constant columns keep unit scale so nothing divides by 0; a column whose spread is below
    ``CONSTANT_SPREAD`` of the widest column's (a slide that jitters by 1e-6 beside joints that
    move by radians) counts as constant, so noise is never blown up to unit variance.
    """

    CONSTANT_SPREAD = 1e-6

    def __init__(self, mean: torch.Tensor, std: torch.Tensor) -> None:
        """Store the column means and scales as buffers (they travel with an exported actor)."""
        super().__init__()
        std = torch.where(std > 1e-12, std, torch.ones_like(std))
        self.register_buffer('mean', mean.to(torch.float64))
        self.register_buffer('std', std.to(torch.float64))

    @staticmethod
    def fit(x: torch.Tensor) -> Standardizer:
        """Column statistics of x (n, d); near-constant columns get unit scale."""
        std = x.std(0).to(torch.float64)
        widest = float(std.max()) if std.numel() else 0.0
        std = torch.where(std > Standardizer.CONSTANT_SPREAD * widest, std, torch.ones_like(std))
        return Standardizer(x.mean(0), std)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """Standardise."""
        return (x - self.mean) / self.std

    def inverse(self, z: torch.Tensor) -> torch.Tensor:
        """Undo :meth:`forward`."""
        return z * self.std + self.mean

    def select(self, index: slice) -> Standardizer:
        """Return the standardiser of a range of columns."""
        return Standardizer(self.mean[index], self.std[index])
