"""
An ensemble of learned dynamics that knows where it is wrong: the members' mean and their spread.

Each member is fitted on a bootstrap of the logged episodes (mixtures of local linear experts, or
probabilistic MLPs); f̄(s, a) is their mean and u(s, a) how far the farthest member lies from it
in the standardised state coordinates of the shared base model. Where the data pin the dynamics
down the members agree; where they do not (few transitions, joint limits, contacts, outside the
log) they part, and u grows. The rollout objective pays a penalty λ · u per step (MOPO's
uncertainty penalty, with the members' disagreement as the estimate of the model's error), λ
scaled on held-out episodes so that the penalty charges what the model gets wrong of the return
there (:func:`calibrate_penalty`).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Protocol

import numpy as np
from poem_ros.core.dataset import Transitions
from poem_ros.core.local_dynamics import Kinematics, LocalDynamics, StateCoordinates
from poem_ros.core.regression import GMR
from poem_ros.core.representation import Standardizer, StateMap
from scipy.stats import spearmanr
import torch

__all__ = [
    'Dynamics',
    'EnsembleDynamics',
    'HeldOutErrors',
    'held_out_errors',
    'calibrate_penalty',
]


class Dynamics(Protocol):
    """What an ensemble member answers: the next raw state and reward of raw rows."""

    kinematics: Kinematics | None

    def step(self, raw_states: torch.Tensor,
             actions: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(f̂(s, a) as raw states, r̂(s, a)) for rows; actions clipped to the limits first."""


RewardModel = Callable[[torch.Tensor, torch.Tensor, torch.Tensor], torch.Tensor]
"""r̂(s, a, s′) on raw rows."""


@dataclass
class EnsembleDynamics(StateCoordinates):
    """
    f̄ = the members' mean, u = the largest member's distance from it in z (the base's scale).

    ``base`` is the model fitted to every logged transition: its standardisers, limits and
    density are the ensemble's, so the reward, the trust region and the actor see one
    coordinate system whichever members predict.
    """

    base: LocalDynamics
    members: Sequence[Dynamics]

    @property
    def kinematics(self) -> Kinematics | None:
        """Return how positions integrate velocities: the base's (every member's alike)."""
        return self.base.kinematics

    @kinematics.setter
    def kinematics(self, value: Kinematics | None) -> None:
        """Set how positions integrate velocities, on the base and on every member alike."""
        self.base.kinematics = value
        for member in self.members:
            member.kinematics = value

    @property
    def gmr(self) -> GMR:
        """Return the base mixture's GMR: the density of the trust region."""
        return self.base.gmr

    @property
    def k(self) -> int:
        """Components of the base mixture."""
        return self.base.k

    @property
    def state_map(self) -> StateMap:
        """Return the base's state map."""
        return self.base.state_map

    @property
    def state_scale(self) -> Standardizer:
        """Return the base's state standardiser."""
        return self.base.state_scale

    @property
    def action_scale(self) -> Standardizer:
        """Return the base's action standardiser."""
        return self.base.action_scale

    @property
    def action_low(self) -> torch.Tensor:
        """Return the base's lower action limits."""
        return self.base.action_low

    @property
    def action_high(self) -> torch.Tensor:
        """Return the base's upper action limits."""
        return self.base.action_high

    def predictions(self, raw_states: torch.Tensor,
                    actions: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Every member's next raw states (B, n, d) and rewards (B, n)."""
        outs = [m.step(raw_states, actions) for m in self.members]
        return torch.stack([o[0] for o in outs]), torch.stack([o[1] for o in outs])

    def step_and_spread(self, raw_states: torch.Tensor, actions: torch.Tensor
                        ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """(f̄(s, a), r̄(s, a), u(s, a)) for rows, from one prediction of every member."""
        nxt, rew = self.predictions(raw_states, actions)
        mean = nxt.mean(0)
        if len(self.members) == 1:
            return mean, rew.mean(0), torch.zeros_like(rew[0])
        gap = self.z(nxt.reshape(-1, nxt.shape[-1])).reshape(nxt.shape[0], nxt.shape[1], -1)
        gap = gap - self.z(mean)[None]
        spread = torch.sqrt((gap ** 2).sum(-1) + 1e-12).max(0).values
        return mean, rew.mean(0), spread

    def step(self, raw_states: torch.Tensor,
             actions: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(f̄(s, a) as raw states, r̄(s, a)): the members' mean."""
        mean, rew, _ = self.step_and_spread(raw_states, actions)
        return mean, rew

    def spread(self, raw_states: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        """u(s, a): how far the farthest member's next state lies from the mean (z units)."""
        return self.step_and_spread(raw_states, actions)[2]


@dataclass(frozen=True)
class HeldOutErrors:
    """
    How wrong the model is on held-out episodes, open loop under the logged actions.

    ``one_step`` and ``h_step``: mean squared error of z(φ(s)) after 1 and H steps;
    ``return_error``: per window, |Σ r̂ − Σ r| over the H steps; ``spread``: per window, Σ u over
    the same steps (what the penalty charges there).
    """

    one_step: float
    h_step: float
    steps: int
    return_error: np.ndarray
    spread: np.ndarray


def _windows(data: Transitions, steps: int, count: int, seed: int) -> np.ndarray:
    """Start rows of up to ``count`` seeded windows of ``steps`` transitions within one episode."""
    ep = data.episodes
    ok = np.flatnonzero(ep[:len(ep) - steps + 1] == ep[steps - 1:]) if len(ep) >= steps else (
        np.zeros(0, dtype=int))
    if ok.size > count:
        ok = np.sort(np.random.default_rng(seed).choice(ok, count, replace=False))
    return ok


def held_out_errors(model: EnsembleDynamics, reward: RewardModel, held: Transitions,
                    steps: int, seed: int, count: int = 256) -> HeldOutErrors:
    """
    Roll ``model`` open loop along seeded windows of held-out episodes under their actions.

    ``reward`` is r̂(s, a, s′) on raw rows. The windows start anywhere inside an episode and stay
    inside it; episodes shorter than ``steps`` give none (then H is their longest length).
    """
    lengths = np.unique(held.episodes, return_counts=True)[1]
    steps = int(max(1, min(steps, lengths.max())))
    starts = _windows(held, steps, count, seed)
    states = torch.as_tensor(held.states)
    actions = torch.as_tensor(held.actions)
    nxt_true = torch.as_tensor(held.next_states)
    rewards = torch.as_tensor(held.rewards)
    with torch.no_grad():
        s = states[starts]
        ret_model = torch.zeros(len(starts), dtype=torch.float64)
        ret_true = torch.zeros(len(starts), dtype=torch.float64)
        paid = torch.zeros(len(starts), dtype=torch.float64)
        first = None
        for t in range(steps):
            a = actions[starts + t]
            nxt, _, u = model.step_and_spread(s, a)
            ret_model += reward(s, a, nxt)
            ret_true += rewards[starts + t]
            paid += u
            if t == 0:
                first = ((model.z(nxt) - model.z(nxt_true[starts])) ** 2).sum(1).mean()
            s = nxt
        last = ((model.z(s) - model.z(nxt_true[starts + steps - 1])) ** 2).sum(1).mean()
    return HeldOutErrors(float(first), float(last), steps,
                         (ret_model - ret_true).abs().numpy(), paid.numpy())


def calibrate_penalty(errors: HeldOutErrors) -> tuple[float, float]:
    """
    λ of the penalty λ · Σ u: median |H-step return error| / median Σ u over held-out windows.

    On a typical held-out window the penalty then charges what the model gets wrong of the
    return there; it is 0 where the spread does not witness the error (its rank correlation
    with the error, returned too, is not positive) or where the members never part.
    """
    err, paid = errors.return_error, errors.spread
    if paid.size < 3 or np.ptp(paid) <= 1e-12 or np.median(paid) <= 1e-12:
        return 0.0, 0.0
    witness = float(spearmanr(paid, err).statistic)
    if not witness > 0:
        return 0.0, witness
    return float(np.median(err) / np.median(paid)), witness
