"""
A probabilistic MLP of the dynamics: the ensemble member MBPO and MOPO use, on our coordinates.

One network maps (z(φ(s)), z(a)) to a Gaussian over (z(φ(s′)) − z(φ(s)), the standardised
reward): a mean and a log-variance per output, the log-variance held between learned soft
bounds (MBPO's), trained by the Gaussian negative log-likelihood with Adam and stopped at the
epoch of lowest held-out error. It speaks in the standardisers of a fitted mixture
(:class:`~poem_ros.core.local_dynamics.LocalDynamics`), so its z coordinates, its action
limits and its kinematics are the mixture's and the two kinds can sit in one ensemble.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np
from poem_ros.core.dataset import Transitions
from poem_ros.core.local_dynamics import Kinematics, LocalDynamics, StateCoordinates
from poem_ros.core.representation import Standardizer, StateMap
import torch
from torch import nn

__all__ = ['MLPSettings', 'MLPDynamics', 'fit_mlp_dynamics']


@dataclass(frozen=True)
class MLPSettings:
    """Width, training length and regularisation of one member; ``seed`` fixes it exactly."""

    hidden: tuple[int, ...] = (200, 200, 200)
    epochs: int = 200
    batch: int = 256
    lr: float = 1e-3
    weight_decay: float = 1e-5
    holdout: float = 0.1
    patience: int = 20
    seed: int = 0


class GaussianNet(nn.Module):
    """(x) → mean and log-variance of ``out`` outputs, the log-variance within soft bounds."""

    def __init__(self, inputs: int, out: int, hidden: tuple[int, ...]) -> None:
        """Build SiLU layers of ``hidden`` widths and the learned log-variance bounds."""
        super().__init__()
        layers: list[nn.Module] = []
        width = inputs
        for h in hidden:
            layers += [nn.Linear(width, h), nn.SiLU()]
            width = h
        self.body = nn.Sequential(*layers)
        self.head = nn.Linear(width, 2 * out)
        self.max_logvar = nn.Parameter(torch.full((out,), 0.5))
        self.min_logvar = nn.Parameter(torch.full((out,), -10.0))
        self.out = out

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Return the mean and the bounded log-variance of every row."""
        y = self.head(self.body(x))
        mean, logvar = y[:, :self.out], y[:, self.out:]
        logvar = self.max_logvar - nn.functional.softplus(self.max_logvar - logvar)
        logvar = self.min_logvar + nn.functional.softplus(logvar - self.min_logvar)
        return mean, logvar


@dataclass
class MLPDynamics(StateCoordinates):
    """f̂, r̂ on raw states and physical actions from one :class:`GaussianNet` (its means)."""

    net: GaussianNet
    state_map: StateMap
    state_scale: Standardizer
    action_scale: Standardizer
    reward_mean: float
    reward_std: float
    action_low: torch.Tensor
    action_high: torch.Tensor
    kinematics: Kinematics | None = None

    def step(self, raw_states: torch.Tensor,
             actions: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(f̂(s, a) as raw states, r̂(s, a)) for rows: the Gaussian's means."""
        mean, _ = self.net(self.inputs(raw_states, actions))
        nxt = self.raw(self.z(raw_states) + mean[:, :-1])
        if self.kinematics is not None:
            nxt = self.kinematics.integrate(raw_states, nxt)
        return nxt, self.reward_mean + self.reward_std * mean[:, -1]


def _targets(base: LocalDynamics, data: Transitions) -> tuple[torch.Tensor, torch.Tensor]:
    """Return the inputs and the targets (Δz of φ, standardised reward) of transitions."""
    s, a = torch.as_tensor(data.states), torch.as_tensor(data.actions)
    x = base.inputs(s, a)
    dz = base.z(torch.as_tensor(data.next_states)) - base.z(s)
    r = (torch.as_tensor(data.rewards) - base.reward_mean) / base.reward_std
    return x, torch.cat([dz, r[:, None]], dim=1)


def fit_mlp_dynamics(data: Transitions, base: LocalDynamics,
                     settings: MLPSettings = MLPSettings(),
                     progress: Callable[[int, float, float], None] | None = None) -> MLPDynamics:
    """
    Train one member on ``data`` in ``base``'s coordinates; keep the epoch of best held-out MSE.

    A seeded ``settings.holdout`` share of the rows (at least one) judges each epoch; training
    stops ``settings.patience`` epochs after the last improvement. float64, as the rollouts are.
    ``progress(epoch, held-out MSE, best so far)`` is told after every epoch (minutes a member
    on a big log).
    """
    gen = torch.Generator().manual_seed(int(settings.seed))
    x, y = _targets(base, data)
    with torch.random.fork_rng():
        torch.manual_seed(int(settings.seed))
        net = GaussianNet(x.shape[1], y.shape[1], settings.hidden).double()
    model = MLPDynamics(net, base.state_map, base.state_scale, base.action_scale,
                        base.reward_mean, base.reward_std, base.action_low, base.action_high,
                        base.kinematics)
    n = x.shape[0]
    order = torch.randperm(n, generator=gen)
    held = order[:max(1, int(round(settings.holdout * n)))]
    train = order[held.numel():] if n > held.numel() else order
    opt = torch.optim.Adam(model.net.parameters(), lr=settings.lr,
                           weight_decay=settings.weight_decay)
    best, best_state, since = np.inf, None, 0
    for epoch in range(settings.epochs):
        for rows in torch.randperm(train.numel(), generator=gen).split(settings.batch):
            idx = train[rows]
            mean, logvar = model.net(x[idx])
            nll = (((mean - y[idx]) ** 2) * torch.exp(-logvar) + logvar).mean()
            bounds = 0.01 * (model.net.max_logvar.sum() - model.net.min_logvar.sum())
            opt.zero_grad(set_to_none=True)
            (nll + bounds).backward()
            opt.step()
        with torch.no_grad():
            err = float(((model.net(x[held])[0] - y[held]) ** 2).mean())
        if err < best - 1e-12:
            best, since = err, 0
            best_state = {k: v.clone() for k, v in model.net.state_dict().items()}
        else:
            since += 1
        if progress is not None:
            progress(epoch + 1, err, best)
        if since >= settings.patience:
            break
    if best_state is not None:
        model.net.load_state_dict(best_state)
    for p in model.net.parameters():
        p.requires_grad_(False)
    return model
