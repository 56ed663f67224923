"""
A value beyond the horizon: V(s) learned by TD(λ) on the actor's own model rollouts.

A short rollout is trustworthy where a long one is not; with γ^T V(s_T) at its end Ĵ still sees
the return past T. V is fitted to the λ-returns of the rollouts the objective has just simulated
(detached) after every gradient step of the actor, as Dreamer and MAAC do; the actor's exact
gradient flows through the rollout into V(s_T).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import torch
from torch import nn

__all__ = ['CriticSettings', 'ValueCritic', 'TdCritic', 'lambda_returns']


@dataclass(frozen=True)
class CriticSettings:
    """
    How V is shaped and trained (rollout.critic_*).

    ``ceiling``: the value of the log's best reward held forever; the log shows no more, so no
    target believes more.
    """

    hidden: tuple[int, ...] = (64, 64)
    lr: float = 1e-3
    steps: int = 5
    lam: float = 0.95
    warmup: int = 500
    seed: int = 0
    ceiling: float = float('inf')


class ValueCritic(nn.Module):
    """V(s) = scale · MLP(z(s)), its last layer zero at the start so that V starts at 0."""

    def __init__(self, z: Callable[[torch.Tensor], torch.Tensor], dim: int,
                 hidden: tuple[int, ...], scale: float, seed: int) -> None:
        super().__init__()
        self.z = z
        gen = torch.Generator().manual_seed(seed)
        widths = (dim, *hidden)
        layers: list[nn.Module] = []
        with torch.random.fork_rng(devices=[]):  # their default draws are overwritten below
            for a, b in zip(widths[:-1], widths[1:]):
                layers += [nn.Linear(a, b, dtype=torch.float64), nn.SiLU()]
            layers.append(nn.Linear(widths[-1], 1, dtype=torch.float64))
        self.net = nn.Sequential(*layers)
        with torch.no_grad():
            for layer in self.net[:-1:2]:
                bound = 1.0 / float(layer.in_features) ** 0.5
                layer.weight.copy_(torch.empty_like(layer.weight).uniform_(-bound, bound,
                                                                           generator=gen))
                layer.bias.zero_()
            self.net[-1].weight.zero_()
            self.net[-1].bias.zero_()
        self.register_buffer('scale', torch.tensor(float(scale), dtype=torch.float64))

    def forward(self, states: torch.Tensor) -> torch.Tensor:
        """Return V of raw states (rows), one value a row."""
        return self.scale * self.net(self.z(states))[..., 0]


def lambda_returns(rewards: torch.Tensor, values: torch.Tensor, gamma: float,
                   lam: float) -> torch.Tensor:
    """
    Return G^λ_t for t < T from rewards r_t (T × N) and values V(s_t) for t ≤ T ((T + 1) × N).

    G^λ_t = r_t + γ ((1 − λ) V(s_{t+1}) + λ G^λ_{t+1}), G^λ_T = V(s_T): λ 0 is the one-step TD
    target, λ 1 the whole rollout's return bootstrapped at its end.
    """
    g = values[-1]
    out = []
    for t in range(rewards.shape[0] - 1, -1, -1):
        g = rewards[t] + gamma * ((1.0 - lam) * values[t + 1] + lam * g)
        out.append(g)
    return torch.stack(out[::-1])


class TdCritic:
    """A :class:`ValueCritic` and its Adam, fitted to λ-returns of simulated rollouts."""

    def __init__(self, critic: ValueCritic, gamma: float, settings: CriticSettings) -> None:
        self.critic = critic
        self.gamma = gamma
        self.settings = settings
        self.opt = torch.optim.Adam(critic.parameters(), lr=settings.lr)
        self.last_loss = float('nan')

    def __call__(self, states: torch.Tensor) -> torch.Tensor:
        """Return V of raw states."""
        return self.critic(states)

    def update(self, states: torch.Tensor, rewards: torch.Tensor, steps: int) -> float:
        """
        Take ``steps`` Adam steps on mean (V(s_t) − G^λ_t)² / scale² of one rollout; its loss.

        ``states`` (T + 1) × N × d and ``rewards`` T × N, both detached. The targets are
        recomputed with the current V at each step (fitted TD(λ)) and held to the values a policy
        can have: at most the ceiling, at least the rollout's worst reward / (1 − γ), so that V
        extrapolating at s_T cannot feed itself.
        """
        horizon, n = rewards.shape
        flat = states.reshape(-1, states.shape[-1])
        scale2 = float(self.critic.scale) ** 2 or 1.0
        ceiling = self.settings.ceiling
        floor = min(float(rewards.min()) / (1.0 - self.gamma), ceiling)
        loss = torch.zeros((), dtype=torch.float64)
        for _ in range(steps):
            with torch.no_grad():
                targets = lambda_returns(rewards, self.critic(flat).reshape(horizon + 1, n),
                                         self.gamma, self.settings.lam).clamp(floor, ceiling)
            self.opt.zero_grad(set_to_none=True)
            pred = self.critic(flat[:horizon * n]).reshape(horizon, n)
            loss = ((pred - targets) ** 2).mean() / scale2
            loss.backward()
            self.opt.step()
        self.opt.zero_grad(set_to_none=True)
        self.last_loss = float(loss.detach())
        return self.last_loss

    def state_dict(self) -> dict[str, Any]:
        """Return the critic's and its optimiser's tensors (a checkpoint's share)."""
        return {'critic': self.critic.state_dict(), 'optimizer': self.opt.state_dict()}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restore what :meth:`state_dict` returned."""
        self.critic.load_state_dict(state['critic'])
        self.opt.load_state_dict(state['optimizer'])
