"""
The fitted POEM model: columns, standardisation, the joint mixture and its regressions.

Column layout of the joint vector (all standardised): φ(s) (dm), a (da), r, q, [continue],
φ(s′) (dm). The optional continue column (1 − terminated) exists only when the data has
terminal transitions; it scales the next-state value by the probability of going on.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from poem_ros.core.dataset import Transitions
from poem_ros.core.mixture import (dirichlet_process_k, EMSettings, fit_mixture, Mixture,
                                   select_components)
from poem_ros.core.qvalues import estimate_q
from poem_ros.core.regression import GMR
from poem_ros.core.representation import Standardizer, StateMap
from poem_ros.core.settings import MixtureSettings, QValueSettings
import torch
from torch import nn

__all__ = ['Layout', 'PoemModel', 'build_columns', 'fit_model', 'dequantize_actions',
           'quantisation_scale', 'REWARD_EXPERTS']

REWARD_EXPERTS = ('linear', 'state', 'constant')


@dataclass(frozen=True)
class Layout:
    """Where each block lives in the joint vector."""

    model_dim: int
    action_dim: int
    has_continue: bool

    @property
    def s(self) -> slice:
        """Model-state columns."""
        return slice(0, self.model_dim)

    @property
    def a(self) -> slice:
        """Return the action columns."""
        return slice(self.model_dim, self.model_dim + self.action_dim)

    @property
    def r(self) -> int:
        """Reward column."""
        return self.model_dim + self.action_dim

    @property
    def q(self) -> int:
        """Return the q column."""
        return self.r + 1

    @property
    def cont(self) -> int | None:
        """Continue column, if any."""
        return self.q + 1 if self.has_continue else None

    @property
    def block_split(self) -> int:
        """First column of the s′ block."""
        return self.q + 1 + int(self.has_continue)

    @property
    def s_next(self) -> slice:
        """Next-model-state columns."""
        return slice(self.block_split, self.block_split + self.model_dim)

    @property
    def dim(self) -> int:
        """Dimension of the joint vector."""
        return self.block_split + self.model_dim

    @property
    def x_index(self) -> list[int]:
        """Input columns of the regressions: (s, a)."""
        return list(range(self.model_dim + self.action_dim))


def quantisation_scale(
    actions: np.ndarray, low: np.ndarray, high: np.ndarray
) -> np.ndarray | None:
    """Bin width per action column when it holds only a few distinct values, else None."""
    widths = []
    for j in range(actions.shape[1]):
        values = np.unique(actions[:, j])
        if values.size > 16 or values.size * 20 > actions.shape[0]:
            return None
        lo = min(low[j], values[0]) if np.isfinite(low[j]) else values[0]
        hi = max(high[j], values[-1]) if np.isfinite(high[j]) else values[-1]
        widths.append((hi - lo) / values.size if values.size > 1 else max(hi - lo, 1.0))
    return np.asarray(widths)


def dequantize_actions(actions: np.ndarray, low: np.ndarray, high: np.ndarray,
                       rng: np.random.Generator) -> np.ndarray:
    """
    Replace each of m discrete action values by a uniform draw in its bin.

    The m-th of [low, high].
    """
    out = actions.copy()
    for j in range(actions.shape[1]):
        values, inverse = np.unique(actions[:, j], return_inverse=True)
        lo = min(low[j], values[0]) if np.isfinite(low[j]) else values[0]
        hi = max(high[j], values[-1]) if np.isfinite(high[j]) else values[-1]
        edges = np.linspace(lo, hi, values.size + 1)
        out[:, j] = rng.uniform(edges[inverse], edges[inverse + 1])
    return out


class PoemModel:
    """Mixture + standardisation + regressions; computes ε_θ(s) for any actor on raw states."""

    def __init__(self, mixture: Mixture, scaler: Standardizer, layout: Layout, state_map: StateMap,
                 reward_experts: str = 'linear') -> None:
        """
        Bind a fitted mixture to its column layout and maps.

        ``reward_experts`` is one of REWARD_EXPERTS.
        """
        if reward_experts not in REWARD_EXPERTS:
            raise ValueError(
                f"reward_experts must be one of {', '.join(REWARD_EXPERTS)}, got"
                f' {reward_experts!r}'
            )
        self.reward_experts = reward_experts
        self.mixture = mixture
        self.scaler = scaler
        self.layout = layout
        self.state_map = state_map
        self.gmr = GMR(mixture, layout.x_index)
        self.x_scale = scaler.select(slice(0, layout.model_dim + layout.action_dim))
        self.s_scale = scaler.select(layout.s)
        self.next_scale = scaler.select(layout.s_next)
        self.reward = self._reward_vector()

    @property
    def k(self) -> int:
        """Return the number of components."""
        return self.mixture.k

    @property
    def feature_dim(self) -> int:
        """Length of ε."""
        return self.gmr.feature_dim

    def _reward_vector(self) -> torch.Tensor:
        """
        χ_r in physical reward units (the standardisation's affine map carried through).

        'linear' keeps GMR's slopes Σ^{x,r}. 'state' regresses r on φ(s) alone within each
        component (the action marginalised), so R̂ is flat in the action and cannot extend a
        tangent plane in a past the logged action band. 'constant' zeroes every slope: R̂ is a
        convex combination of the component mean rewards.
        """
        chi = self.gmr.chi(self.layout.r)
        mean, std = self.scaler.mean[self.layout.r], self.scaler.std[self.layout.r]
        if self.reward_experts == 'linear':
            slopes = chi[self.k:]
        elif self.reward_experts == 'state':
            slopes = self._state_slopes()
        else:
            slopes = torch.zeros_like(chi[self.k:])
        return torch.cat([mean + std * chi[:self.k], std * slopes])

    def _state_slopes(self) -> torch.Tensor:
        """
        Σ^{xx} w, w = (Σ^{ss}⁻¹ Σ^{s,r}, 0).

        The slots of χ_r whose expert is r on φ(s) only, per component.
        """
        cov = self.mixture.covariances
        xi = torch.as_tensor(self.layout.x_index, dtype=torch.long)
        ds = self.layout.model_dim
        sxx = cov[:, xi][:, :, xi]
        sxr = cov[:, xi, self.layout.r]
        w = torch.zeros_like(sxr)
        w[:, :ds] = torch.linalg.solve(sxx[:, :ds, :ds], sxr[:, :ds].unsqueeze(-1)).squeeze(-1)
        return (sxx @ w.unsqueeze(-1)).squeeze(-1).reshape(-1)

    def continuation(self) -> torch.Tensor | None:
        """Per-component probability that a transition goes on (None without terminals)."""
        if self.layout.cont is None:
            return None
        c = self.scaler.inverse(self.mixture.means)[:, self.layout.cont]
        return torch.clamp(c, 0.0, 1.0)

    def inputs(self, raw_states: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        """Standardised regression inputs x = (φ(s), a)."""
        return self.x_scale(torch.cat([self.state_map.forward(raw_states), actions], dim=-1))

    def features(self, raw_states: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        """ε(s, a) for raw states and physical actions."""
        return self.gmr.features(self.inputs(raw_states, actions))

    def policy_features(self, raw_states: torch.Tensor, actor: nn.Module) -> torch.Tensor:
        """ε_θ(s) = ε(s, π_θ(s))."""
        return self.features(raw_states, actor(raw_states))

    def next_to_raw(self, z: torch.Tensor) -> torch.Tensor:
        """Standardised s′-block coordinates to raw physical states."""
        return self.state_map.inverse(self.next_scale.inverse(z))

    def next_state_gaussians(self) -> tuple[torch.Tensor, torch.Tensor]:
        """Per-component s′ means (k, dm) and Cholesky factors (k, dm, dm), standardised."""
        sl = self.layout.s_next
        cov = self.mixture.covariances[:, sl, sl]
        return self.mixture.means[:, sl], torch.linalg.cholesky(cov)

    def log_density(self, raw_states: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        """Return log p(s, a) under the mixture's input marginal (standardised coordinates)."""
        return self.gmr.log_marginal(self.inputs(raw_states, actions))

    def to_numpy(self) -> dict[str, np.ndarray]:
        """Everything needed to rebuild the model, for mixture.npz."""
        out = self.mixture.to_numpy()
        out.update(
            scaler_mean=self.scaler.mean.numpy(),
            scaler_std=self.scaler.std.numpy(),
            layout=np.asarray(
                [self.layout.model_dim, self.layout.action_dim, int(self.layout.has_continue)]
            ),
            state_dim=np.asarray(self.state_map.state_dim),
            angles=np.asarray(self.state_map.angles, dtype=np.int64),
            dropped=np.asarray(self.state_map.dropped, dtype=np.int64),
            reward_experts=np.asarray(self.reward_experts),
        )
        return out

    @staticmethod
    def from_numpy(arrays: dict[str, np.ndarray]) -> PoemModel:
        """Inverse of :meth:`to_numpy`."""
        dm, da, cont = (int(v) for v in arrays['layout'])
        return PoemModel(
            Mixture.from_numpy(arrays),
            Standardizer(
                torch.as_tensor(arrays['scaler_mean']), torch.as_tensor(arrays['scaler_std'])
            ),
            Layout(dm, da, bool(cont)),
            StateMap.from_dict(arrays),
            str(arrays['reward_experts']) if 'reward_experts' in arrays else 'linear',
        )


def build_columns(data: Transitions, state_map: StateMap, gamma: float, settings: MixtureSettings,
                  action_low: np.ndarray, action_high: np.ndarray, rng: np.random.Generator,
                  qvalue: QValueSettings = QValueSettings()) -> tuple[np.ndarray, Layout]:
    """
    Return the joint matrix (n, D) in physical units.

    With q estimated and discrete actions handled.
    """
    phi = state_map.forward(torch.as_tensor(data.states)).numpy()
    phi_next = state_map.forward(torch.as_tensor(data.next_states)).numpy()
    actions = data.actions
    if settings.dequantize and quantisation_scale(actions, action_low, action_high) is not None:
        actions = dequantize_actions(actions, action_low, action_high, rng)
    feats = np.concatenate([phi, actions], axis=1)
    scale = feats.std(0)
    scale[scale == 0] = 1.0
    q = estimate_q(data, phi / scale[:phi.shape[1]], phi_next / scale[:phi.shape[1]], gamma,
                   qvalue.kind, qvalue.iterations)
    has_cont = bool(data.terminated.any())
    cols = [phi, actions, data.rewards[:, None], q[:, None]]
    if has_cont:
        cols.append((~data.terminated).astype(np.float64)[:, None])
    cols.append(phi_next)
    return np.concatenate(cols, axis=1), Layout(state_map.model_dim, data.action_dim, has_cont)


def _variance_floor(
    data: Transitions,
    layout: Layout,
    scaler: Standardizer,
    settings: MixtureSettings,
    low: np.ndarray,
    high: np.ndarray,
) -> tuple[float, ...] | None:
    """Per-column std floor (standardised): actions at their quantisation scale, if discrete."""
    if settings.action_floor in ('off', 0, 0.0):
        return None
    if settings.action_floor == 'auto':
        width = quantisation_scale(data.actions, low, high)
        if width is None or settings.dequantize:
            return None
        phys = width / np.sqrt(12.0)
    else:
        phys = np.full(layout.action_dim, float(settings.action_floor))
    floor = np.zeros(layout.dim)
    floor[layout.a] = phys / scaler.std[layout.a].numpy()
    return tuple(float(f) for f in floor)


def fit_model(
    data: Transitions,
    state_map: StateMap,
    gamma: float,
    settings: MixtureSettings,
    action_low: np.ndarray,
    action_high: np.ndarray,
    seed: int,
    qvalue: QValueSettings = QValueSettings(),
    progress: Callable[[int, float], None] | None = None,
) -> tuple[PoemModel, dict[int, float]]:
    """
    Build columns, standardise and fit the constrained mixture.

    k from the list by BIC, or by a Dirichlet process truncated at the list's largest k;
    ``progress(EM iteration, mean log-likelihood)`` as EM goes.
    """
    rng = np.random.default_rng(seed)
    joint, layout = build_columns(
        data, state_map, gamma, settings, action_low, action_high, rng, qvalue
    )
    x = torch.as_tensor(joint)
    scaler = Standardizer.fit(x)
    z = scaler(x).numpy()
    em = EMSettings(
        block_split=layout.block_split if settings.covariance == 'block' else None,
        ridge=settings.ridge,
        tol=settings.tol,
        max_iter=settings.max_iter,
        kmeans_init=settings.kmeans_init,
        seed=seed,
        variance_floor=_variance_floor(data, layout, scaler, settings, action_low, action_high),
        shard_rows=settings.shard_rows or None,
        engine=settings.engine,
        workers=settings.workers,
    )
    if settings.select_k == 'dp':
        k, _ = dirichlet_process_k(z, max(settings.components), seed)
        mixture, scores = fit_mixture(z, k, em, progress), {}
    elif len(settings.components) == 1:
        mixture, scores = fit_mixture(z, settings.components[0], em, progress), {}
    else:
        mixture, scores = select_components(z, list(settings.components), em, progress)
    return PoemModel(mixture, scaler, layout, state_map, settings.reward_experts), scores
