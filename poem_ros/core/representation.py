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
    """
    Raw state (…, ds) → model state (…, dm).

    Each index in ``angles`` becomes (cos, sin); each in ``dropped`` is left out: a floating
    base's position along the ground, which the task is invariant to (gymnasium's locomotion
    observations leave it out the same way).
    """

    state_dim: int
    angles: tuple[int, ...] = ()
    dropped: tuple[int, ...] = ()

    @property
    def model_dim(self) -> int:
        """Dimension of the model state."""
        return self.state_dim + len(self.angles) - len(self.dropped)

    @classmethod
    def from_dict(cls, tree: dict[str, object]) -> StateMap:
        """Inverse of :meth:`to_dict` (files written before ``dropped`` existed have none)."""
        return cls(int(tree['state_dim']), tuple(int(i) for i in tree['angles']),
                   tuple(int(i) for i in tree.get('dropped', ())))

    def forward(self, raw: torch.Tensor) -> torch.Tensor:
        """Raw physical states to the model representation."""
        if not self.angles and not self.dropped:
            return raw
        cols = []
        for j in range(self.state_dim):
            if j in self.dropped:
                continue
            if j in self.angles:
                cols += [torch.cos(raw[..., j]), torch.sin(raw[..., j])]
            else:
                cols.append(raw[..., j])
        return torch.stack(cols, dim=-1)

    def inverse(self, model: torch.Tensor) -> torch.Tensor:
        """
        Model states (possibly off the circle, e.g. Gaussian samples) back to raw states.

        A dropped entry comes back as 0: the model does not know it, and nothing it feeds reads it.
        """
        if not self.angles and not self.dropped:
            return model
        cols, j = [], 0
        for i in range(self.state_dim):
            if i in self.dropped:
                cols.append(torch.zeros_like(model[..., 0]))
            elif i in self.angles:
                cols.append(torch.atan2(model[..., j + 1], model[..., j]))
                j += 2
            else:
                cols.append(model[..., j])
                j += 1
        return torch.stack(cols, dim=-1)

    def to_dict(self) -> dict[str, object]:
        """JSON-able form."""
        return {'state_dim': self.state_dim, 'angles': list(self.angles),
                'dropped': list(self.dropped)}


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
