"""
Dynamics and reward from a full-covariance mixture by GMR's local linear experts.

docs/method.md §5 e, §11.

One joint mixture over (φ(s), a, r, φ(s′)), standardised, with full covariances: inside a component
s′ depends linearly on (s, a), so ∂s′/∂a survives (the block constraint drops it). f̂(s, a) = Σ_i
ε_i(x)[µ_i^{s′} + G_i(x − µ_i^x)] and r̂ likewise are GMR's conditional means. k_g is chosen by
held-out one-step prediction error of f̂.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
from poem_ros.core.dataset import Transitions
from poem_ros.core.mixture import EMSettings, fit_mixture
from poem_ros.core.model import dequantize_actions, quantisation_scale
from poem_ros.core.regression import GMR
from poem_ros.core.representation import Standardizer, StateMap
from poem_ros.errors import MixtureError
import torch

__all__ = [
    'StateCoordinates',
    'Kinematics',
    'LocalDynamics',
    'fit_local_dynamics',
    'choose_components',
    'joint_columns',
    'spread_actions',
]


@dataclass(frozen=True)
class Kinematics:
    """
    Where a state holds positions and their velocities: q′ = q + dt (q̇ + q̇′) / 2.

    The mixture then predicts only the velocities; positions follow from them, so a state at rest
    stays where it is, however coarse the model is at rest.
    """

    positions: tuple[int, ...]
    velocities: tuple[int, ...]
    dt: float

    def integrate(self, states: torch.Tensor, predicted: torch.Tensor) -> torch.Tensor:
        """Return ``predicted`` with its positions replaced by the trapezoid of the velocities."""
        q, v = list(self.positions), list(self.velocities)
        moved = states[:, q] + 0.5 * self.dt * (states[:, v] + predicted[:, v])
        out = predicted.clone()
        out[:, q] = moved
        return out


class StateCoordinates:
    """
    The mixture's coordinates, shared by every model of f̂ that speaks in them.

    z(φ(s)) and back, the action limits, the models' input (z(φ(s)), z(a)) and the one-step
    error; from ``state_map``, ``state_scale``, ``action_scale``, ``action_low``, ``action_high``
    and ``step`` of the class that uses it (a mixture, an MLP member, an ensemble).
    """

    def z(self, raw_states: torch.Tensor) -> torch.Tensor:
        """Standardised φ(s): the coordinates of the value basis."""
        return self.state_scale(self.state_map.forward(raw_states))

    def raw(self, z: torch.Tensor) -> torch.Tensor:
        """Standardised φ coordinates (possibly off the angles' circles) back to raw states."""
        return self.state_map.inverse(self.state_scale.inverse(z))

    def clip(self, actions: torch.Tensor) -> torch.Tensor:
        """Actions clipped to the limits, as the robot applies them."""
        return torch.maximum(torch.minimum(actions, self.action_high), self.action_low)

    def inputs(self, raw_states: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        """Return a model's input (z(φ(s)), z(a)) of rows, the actions clipped first."""
        return torch.cat([self.z(raw_states), self.action_scale(self.clip(actions))], dim=-1)

    def one_step_error(self, data: Transitions) -> float:
        """Mean squared error of the standardised φ(s′) predicted for transitions."""
        with torch.no_grad():
            pred, _ = self.step(torch.as_tensor(data.states), torch.as_tensor(data.actions))
            err = self.z(pred) - self.z(torch.as_tensor(data.next_states))
        return float((err ** 2).sum(1).mean())


@dataclass
class LocalDynamics(StateCoordinates):
    """
    f̂, r̂ on raw states and physical actions.

    ``state_scale`` standardises φ(s) and φ(s′) alike.
    """

    gmr: GMR
    state_map: StateMap
    state_scale: Standardizer
    action_scale: Standardizer
    reward_mean: float
    reward_std: float
    action_low: torch.Tensor
    action_high: torch.Tensor
    kinematics: Kinematics | None = None

    def __post_init__(self) -> None:
        """
        Return the χ columns of φ(s′) and r, stacked once.

        One matrix product predicts both.
        """
        dm, da = self.state_map.model_dim, int(self.action_scale.mean.shape[0])
        targets = [dm + da + 1 + j for j in range(dm)] + [dm + da]
        self.chi = torch.stack([self.gmr.chi(t) for t in targets], dim=1)

    @property
    def k(self) -> int:
        """Components of the mixture."""
        return self.gmr.k

    def step(
        self, raw_states: torch.Tensor, actions: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """(f̂(s, a) as raw states, r̂(s, a)) for rows; actions are clipped to the limits first."""
        y = self.gmr.features(self.inputs(raw_states, actions)) @ self.chi
        nxt = self.raw(y[:, :-1])
        if self.kinematics is not None:
            nxt = self.kinematics.integrate(raw_states, nxt)
        return nxt, self.reward_mean + self.reward_std * y[:, -1]


def spread_actions(data: Transitions, low: np.ndarray, high: np.ndarray, seed: int) -> np.ndarray:
    """
    Return the logged actions, discrete ones spread uniformly over their bins (seeded).

    What the mixture models.
    """
    if quantisation_scale(data.actions, low, high) is None:
        return data.actions
    return dequantize_actions(data.actions, low, high, np.random.default_rng(seed))


def joint_columns(data: Transitions, state_map: StateMap, low: np.ndarray, high: np.ndarray,
                  seed: int) -> np.ndarray:
    """(φ(s), a, r, φ(s′)) in physical units, discrete logged actions spread over their bins."""
    actions = spread_actions(data, low, high, seed)
    phi = state_map.forward(torch.as_tensor(data.states)).numpy()
    phi_next = state_map.forward(torch.as_tensor(data.next_states)).numpy()
    return np.concatenate([phi, actions, data.rewards[:, None], phi_next], axis=1)


def fit_local_dynamics(
    data: Transitions,
    state_map: StateMap,
    k: int,
    low: np.ndarray,
    high: np.ndarray,
    em: EMSettings,
) -> LocalDynamics:
    """
    EM with full covariances on the standardised joint.

    φ(s) and φ(s′) share one scale, so f̂ maps the basis's coordinates into themselves.
    """
    joint = torch.as_tensor(joint_columns(data, state_map, low, high, em.seed))
    dm, da = state_map.model_dim, data.action_dim
    s_scale = Standardizer.fit(torch.cat([joint[:, :dm], joint[:, dm + da + 1:]], dim=0))
    a_scale = Standardizer.fit(joint[:, dm:dm + da])
    r = joint[:, dm + da]
    r_mean, r_std = float(r.mean()), float(r.std())
    r_std = r_std if r_std > 1e-12 else 1.0
    z = torch.cat(
        [
            s_scale(joint[:, :dm]),
            a_scale(joint[:, dm:dm + da]),
            ((r - r_mean) / r_std)[:, None],
            s_scale(joint[:, dm + da + 1:]),
        ],
        dim=1,
    )
    mixture = fit_mixture(z.numpy(), k, replace(em, block_split=None))
    gmr = GMR(mixture, list(range(dm + da)))
    return LocalDynamics(
        gmr,
        state_map,
        s_scale,
        a_scale,
        r_mean,
        r_std,
        torch.as_tensor(low, dtype=torch.float64),
        torch.as_tensor(high, dtype=torch.float64),
    )


def choose_components(
    train: Transitions,
    held: Transitions,
    state_map: StateMap,
    candidates: list[int],
    low: np.ndarray,
    high: np.ndarray,
    em: EMSettings,
    keep: dict[int, LocalDynamics] | None = None,
) -> tuple[int, dict[int, float]]:
    """
    Return the k_g of ``candidates`` whose f̂ predicts held-out next states best.

    f̂ is fitted on ``train`` and judged on ``held`` (standardised squared error); also every
    candidate's error. Candidates the training split cannot support are skipped. ``keep``, where
    given, receives each candidate's f̂ of the training split (k → f̂).
    """
    dim = 2 * state_map.model_dim + train.action_dim + 1
    usable = [k for k in candidates if len(train) >= k * (dim + 1)]
    if not usable:
        raise MixtureError(
            f'{len(train)} training transitions cannot support any of k_g {candidates} in {dim}'
            f' dimensions (need {min(candidates) * (dim + 1)}); give averager.components a'
            ' smaller k'
        )
    fitted = {k: fit_local_dynamics(train, state_map, k, low, high, em) for k in usable}
    errors = {k: f.one_step_error(held) for k, f in fitted.items()}
    if keep is not None:
        keep.update(fitted)
    return min(errors, key=errors.__getitem__), errors
