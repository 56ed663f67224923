"""Constrained Gaussian mixture over the joint transition vector, fitted by EM (POEM.md §3).

Block-diagonal covariances keep s' independent of (s, a, r, q) inside a component; the
constrained M-step is the full weighted covariance with the cross block zeroed, which is the
exact maximum-likelihood step because the Gaussian log-likelihood splits over the blocks.
Everything is float64 torch, vectorised over samples and components (chunked over samples).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import torch
from sklearn.cluster import KMeans
from sklearn.mixture import BayesianGaussianMixture

from poem_ros.errors import MixtureError

__all__ = ['MixtureError', 'Mixture', 'EMSettings', 'fit_mixture', 'select_components', 'log_gaussian', 'bic',
           'dirichlet_process_k']

_CHUNK_ELEMENTS = 1 << 22


@dataclass
class Mixture:
    """Weights (k,), means (k, D), covariances (k, D, D) in standardised coordinates."""

    weights: torch.Tensor
    means: torch.Tensor
    covariances: torch.Tensor
    log_likelihood: float = float('nan')
    history: list[float] = field(default_factory=list)
    converged: bool = False

    @property
    def k(self) -> int:
        """Number of components."""
        return int(self.weights.shape[0])

    @property
    def dim(self) -> int:
        """Dimension of the joint vector."""
        return int(self.means.shape[1])

    def marginal(self, index: list[int] | np.ndarray) -> Mixture:
        """The mixture of the selected coordinates (exact for Gaussians)."""
        idx = torch.as_tensor(np.asarray(index), dtype=torch.long)
        return Mixture(self.weights, self.means[:, idx], self.covariances[:, idx][:, :, idx])

    def log_density(self, x: torch.Tensor) -> torch.Tensor:
        """log p(x) of rows of x (n, D)."""
        return torch.logsumexp(torch.log(self.weights) + log_gaussian(x, self.means, self.covariances), dim=1)

    def to_numpy(self) -> dict[str, np.ndarray]:
        """Arrays for ``np.savez``."""
        return {'weights': self.weights.numpy(), 'means': self.means.numpy(),
                'covariances': self.covariances.numpy(),
                'log_likelihood_history': np.asarray(self.history, dtype=np.float64)}

    @staticmethod
    def from_numpy(arrays: dict[str, np.ndarray]) -> Mixture:
        """Inverse of :meth:`to_numpy`."""
        hist = [float(x) for x in arrays.get('log_likelihood_history', [])]
        return Mixture(torch.as_tensor(arrays['weights'], dtype=torch.float64),
                       torch.as_tensor(arrays['means'], dtype=torch.float64),
                       torch.as_tensor(arrays['covariances'], dtype=torch.float64),
                       hist[-1] if hist else float('nan'), hist, True)


@dataclass(frozen=True)
class EMSettings:
    """How EM runs: covariance structure, ridge, tolerance, iterations, variance floors, seed."""

    block_split: int | None = None
    ridge: float = 1e-6
    tol: float = 1e-6
    max_iter: int = 300
    kmeans_init: int = 1
    seed: int = 0
    variance_floor: tuple[float, ...] | None = None


def log_gaussian(x: torch.Tensor, means: torch.Tensor, covariances: torch.Tensor) -> torch.Tensor:
    """log N(x_n | µ_i, Σ_i) for all pairs: (n, k), via inverse Cholesky factors, chunked over n."""
    chol = torch.linalg.cholesky(covariances)
    eye = torch.eye(x.shape[1], dtype=x.dtype).expand_as(chol)
    inv_t = torch.linalg.solve_triangular(chol, eye, upper=False).transpose(1, 2)
    half_logdet = torch.log(torch.diagonal(chol, dim1=-2, dim2=-1)).sum(-1)
    dim = x.shape[1]
    const = -0.5 * dim * math.log(2.0 * math.pi) - half_logdet
    shift = (means.unsqueeze(1) @ inv_t).squeeze(1)
    k = means.shape[0]
    stacked = inv_t.permute(1, 0, 2).reshape(dim, k * dim)
    step = max(1, _CHUNK_ELEMENTS // max(1, k * dim))
    out = []
    for start in range(0, x.shape[0], step):
        white = (x[start:start + step] @ stacked).view(-1, k, dim) - shift
        out.append(const - 0.5 * (white * white).sum(-1))
    return torch.cat(out, dim=0)


def _outer(x: torch.Tensor) -> torch.Tensor:
    """Row-wise x xᵀ flattened (n, D²): computed once per fit, shared by both EM steps."""
    return (x.unsqueeze(2) * x.unsqueeze(1)).reshape(x.shape[0], -1)


def _m_step(x: torch.Tensor, outer: torch.Tensor, resp: torch.Tensor,
            s: EMSettings) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Weighted means and constrained covariances; dead components get the global moments."""
    n, dim = x.shape
    nk = resp.sum(0)
    alive = nk > 1e-8 * n
    safe = torch.where(alive, nk, torch.ones_like(nk))
    means = (resp.T @ x) / safe.unsqueeze(1)
    second = (resp.T @ outer).reshape(-1, dim, dim) / safe.view(-1, 1, 1)
    cov = second - means.unsqueeze(2) * means.unsqueeze(1)
    cov = 0.5 * (cov + cov.transpose(1, 2))
    if s.block_split is not None:
        cov[:, :s.block_split, s.block_split:] = 0.0
        cov[:, s.block_split:, :s.block_split] = 0.0
    if not bool(alive.all()):
        cov[~alive] = torch.cov(x.T).expand(int((~alive).sum()), dim, dim) if n > 1 else torch.eye(dim, dtype=x.dtype)
        means[~alive] = x.mean(0)
    if s.variance_floor is not None:
        floor = torch.as_tensor(s.variance_floor, dtype=x.dtype) ** 2
        diag = torch.diagonal(cov, dim1=1, dim2=2)
        cov = cov + torch.diag_embed(torch.clamp(floor - diag, min=0.0))
    cov = cov + s.ridge * torch.eye(dim, dtype=x.dtype)
    weights = torch.clamp(nk / n, min=1e-12)
    return weights / weights.sum(), means, cov


def _e_step(x: torch.Tensor, outer: torch.Tensor, weights: torch.Tensor, means: torch.Tensor,
            cov: torch.Tensor) -> tuple[torch.Tensor, float]:
    """Responsibilities (n, k) and the mean log-likelihood.

    The Mahalanobis forms are expanded, xᵀPx − 2xᵀPµ + µᵀPµ, so two matrix products over the
    precomputed x xᵀ replace an (n, k, D) intermediate (standardised data keeps this accurate).
    """
    chol = torch.linalg.cholesky(cov)
    prec = torch.cholesky_inverse(chol)
    pmu = (prec @ means.unsqueeze(2)).squeeze(2)
    maha = outer @ prec.reshape(prec.shape[0], -1).T - 2.0 * (x @ pmu.T) + (pmu * means).sum(1)
    half_logdet = torch.log(torch.diagonal(chol, dim1=-2, dim2=-1)).sum(-1)
    log_n = -0.5 * x.shape[1] * math.log(2.0 * math.pi) - half_logdet - 0.5 * maha
    logp = torch.log(weights) + log_n
    norm = torch.logsumexp(logp, dim=1, keepdim=True)
    return torch.exp(logp - norm), float(norm.mean())


def check_supported(n: int, dim: int, k: int) -> None:
    """Refuse a k that leaves fewer samples per component than parameters of a covariance."""
    if n < k * (dim + 1):
        raise MixtureError(f'{n} samples cannot support {k} components in {dim} dimensions '
                           f'(need at least {k * (dim + 1)}; lower mixture.components)')


def fit_mixture(x: np.ndarray | torch.Tensor, k: int, settings: EMSettings) -> Mixture:
    """Fit a k-component (block-)constrained mixture to standardised data by EM from k-means."""
    xt = torch.as_tensor(np.asarray(x), dtype=torch.float64)
    n, dim = xt.shape
    check_supported(n, dim, k)
    km = KMeans(n_clusters=k, n_init=settings.kmeans_init, random_state=settings.seed).fit(xt.numpy())
    resp = torch.zeros(n, k, dtype=torch.float64)
    resp[torch.arange(n), torch.as_tensor(km.labels_, dtype=torch.long)] = 1.0
    outer = _outer(xt)
    weights, means, cov = _m_step(xt, outer, resp, settings)
    history: list[float] = []
    converged = False
    for _ in range(settings.max_iter):
        resp, ll = _e_step(xt, outer, weights, means, cov)
        history.append(ll)
        if len(history) > 1 and abs(history[-1] - history[-2]) < settings.tol * max(1.0, abs(history[-1])):
            converged = True
            break
        weights, means, cov = _m_step(xt, outer, resp, settings)
    return Mixture(weights, means, cov, history[-1], history, converged)


def bic(mixture: Mixture, n: int, block_split: int | None) -> float:
    """Bayesian information criterion, lower is better."""
    dim = mixture.dim
    if block_split is None:
        cov_params = dim * (dim + 1) // 2
    else:
        b = dim - block_split
        cov_params = block_split * (block_split + 1) // 2 + b * (b + 1) // 2
    params = (mixture.k - 1) + mixture.k * (dim + cov_params)
    return -2.0 * mixture.log_likelihood * n + params * math.log(n)


def select_components(x: np.ndarray, candidates: list[int], settings: EMSettings) -> tuple[Mixture, dict[int, float]]:
    """Fit every candidate k (that the data supports) and keep the lowest BIC."""
    n, dim = np.asarray(x).shape
    usable = [k for k in candidates if n >= k * (dim + 1)]
    if not usable:
        check_supported(n, dim, min(candidates))
    if len(usable) == 1:
        return fit_mixture(x, usable[0], settings), {}
    scores: dict[int, float] = {}
    best: Mixture | None = None
    for k in usable:
        m = fit_mixture(x, k, settings)
        scores[k] = bic(m, n, settings.block_split)
        if best is None or scores[k] <= min(scores.values()):
            best = m
    assert best is not None
    return best, scores


def dirichlet_process_k(x: np.ndarray, max_k: int, seed: int, min_samples: int | None = None) -> tuple[int, np.ndarray]:
    """k from a truncated Dirichlet-process mixture (scikit-learn's variational fit, full covariances).

    The components that keep at least ``min_samples`` (default dim + 1) of the data's weight are
    counted; returns (k, sorted weights of every component of the truncation).
    """
    x = np.asarray(x, dtype=np.float64)
    n, dim = x.shape
    need = dim + 1 if min_samples is None else min_samples
    max_k = max(1, min(max_k, n // need))
    dp = BayesianGaussianMixture(n_components=max_k, covariance_type='full',
                                 weight_concentration_prior_type='dirichlet_process', max_iter=500,
                                 init_params='kmeans', reg_covar=1e-6, random_state=seed).fit(x)
    weights = np.sort(dp.weights_)[::-1]
    k = int(np.count_nonzero(weights * n >= need))
    return max(1, k), weights
