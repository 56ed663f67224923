"""
GMR (docs/method.md §4) against textbook formulas.

Conditional means, features, responsibilities and linear experts.
"""

from __future__ import annotations

import numpy as np
from poem_ros.core.mixture import Mixture
from poem_ros.core.regression import GMR
import pytest
from scipy.special import logsumexp
from scipy.stats import multivariate_normal
import torch


def _mixture(k: int, dim: int, seed: int) -> Mixture:
    """Return a random full-covariance mixture (well conditioned, distinct means)."""
    rng = np.random.default_rng(seed)
    w = rng.uniform(0.5, 1.5, k)
    a = rng.normal(size=(k, dim, dim))
    cov = a @ a.transpose(0, 2, 1) / dim + 0.3 * np.eye(dim)
    mu = rng.normal(scale=1.5, size=(k, dim))
    return Mixture(torch.as_tensor(w / w.sum()), torch.as_tensor(mu), torch.as_tensor(cov))


def _np(m: Mixture) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    return m.weights.numpy(), m.means.numpy(), m.covariances.numpy()


def _conditional_mean(
    mu: np.ndarray, cov: np.ndarray, xi: list[int], y: int, x: np.ndarray
) -> np.ndarray:
    """µ_y + Σ_yx Σ_xx⁻¹ (x − µ_x) for rows of x."""
    sxx = cov[np.ix_(xi, xi)]
    syx = cov[y, xi]
    return mu[y] + (x - mu[xi]) @ np.linalg.solve(sxx, syx)


X_INDICES = [[0, 1, 2], [0, 2, 3]]  # a prefix (as PoemModel uses) and a non-contiguous choice


@pytest.mark.parametrize('x_index', X_INDICES)
def test_one_component_predict_is_the_gaussian_conditional_mean(x_index: list[int]) -> None:
    m = _mixture(1, 5, seed=0)
    _, mu, cov = _np(m)
    gmr = GMR(m, x_index)
    x = np.random.default_rng(1).normal(size=(9, 3)) * 2
    y = [c for c in range(5) if c not in x_index][0]
    got = gmr.predict(torch.as_tensor(x), y).numpy()
    np.testing.assert_allclose(
        got, _conditional_mean(mu[0], cov[0], x_index, y, x), rtol=1e-11, atol=1e-11
    )


@pytest.mark.parametrize('x_index', X_INDICES)
def test_k_components_predict_is_responsibility_weighted_conditional_means(
    x_index: list[int],
) -> None:
    k = 4
    m = _mixture(k, 5, seed=2)
    w, mu, cov = _np(m)
    gmr = GMR(m, x_index)
    x = np.random.default_rng(3).normal(size=(11, 3)) * 1.5
    dens = np.stack(
        [
            w[i] * multivariate_normal(mu[i, x_index], cov[i][np.ix_(x_index, x_index)]).pdf(x)
            for i in range(k)
        ],
        axis=1,
    )
    resp = dens / dens.sum(1, keepdims=True)
    for y in [c for c in range(5) if c not in x_index]:
        want = sum(resp[:, i] * _conditional_mean(mu[i], cov[i], x_index, y, x) for i in range(k))
        got = gmr.predict(torch.as_tensor(x), y).numpy()
        np.testing.assert_allclose(got, want, rtol=1e-9, atol=1e-10)
    feats = gmr.features(torch.as_tensor(x)).numpy()
    np.testing.assert_allclose(feats[:, :k], resp, rtol=1e-9, atol=1e-12)
    # the linear slots are resp_i (x − µ_i)ᵀ Σ_i⁻¹, component by component
    lin = feats[:, k:].reshape(len(x), k, 3)
    for i in range(k):
        want_i = (
            resp[:, i:i + 1]
            * np.linalg.solve(cov[i][np.ix_(x_index, x_index)], (x - mu[i, x_index]).T).T
        )
        np.testing.assert_allclose(lin[:, i], want_i, rtol=1e-9, atol=1e-12)


def test_feature_layout_and_responsibilities_sum_to_one() -> None:
    k = 5
    m = _mixture(k, 6, seed=4)
    gmr = GMR(m, [0, 1, 2, 3])
    assert gmr.feature_dim == (1 + 4) * k
    x = torch.as_tensor(np.random.default_rng(5).normal(size=(50, 4)) * 3)
    f = gmr.features(x)
    assert f.shape == (50, gmr.feature_dim)
    assert torch.all(f[:, :k] >= 0)
    torch.testing.assert_close(
        f[:, :k].sum(1), torch.ones(50, dtype=torch.float64), rtol=0, atol=1e-12
    )


def test_responsibilities_stay_finite_far_from_the_data() -> None:
    k = 4
    m = _mixture(k, 5, seed=6)
    gmr = GMR(m, [0, 1, 2])
    x = torch.tensor([[1e3, 1e3, 1e3], [-1e3, 0.0, 1e3], [0.0, -1e3, 0.0]], dtype=torch.float64)
    log_resp, _ = gmr.log_responsibilities(x)
    f = gmr.features(x)
    assert torch.isfinite(log_resp).all() and torch.isfinite(f).all()
    torch.testing.assert_close(
        f[:, :k].sum(1), torch.ones(3, dtype=torch.float64), rtol=0, atol=1e-12
    )
    # in linear density space every component underflows to 0 here; log space keeps the argmax
    # exact
    w, mu, cov = _np(m)
    logp = np.stack(
        [
            np.log(w[i]) + multivariate_normal(mu[i, :3], cov[i, :3, :3]).logpdf(x.numpy())
            for i in range(k)
        ],
        axis=1,
    )
    assert np.all(np.exp(logp) == 0.0)
    np.testing.assert_allclose(
        log_resp.numpy(), logp - logsumexp(logp, axis=1, keepdims=True), rtol=1e-9, atol=1e-6
    )
    assert torch.isfinite(gmr.predict(x, 4)).all()


def test_log_marginal_is_the_log_mixture_density() -> None:
    k = 3
    m = _mixture(k, 5, seed=7)
    w, mu, cov = _np(m)
    xi = [0, 1, 2]
    gmr = GMR(m, xi)
    x = np.random.default_rng(8).normal(size=(13, 3)) * 2
    want = np.log(
        sum(w[i] * multivariate_normal(mu[i, xi], cov[i][np.ix_(xi, xi)]).pdf(x) for i in range(k))
    )
    np.testing.assert_allclose(gmr.log_marginal(torch.as_tensor(x)).numpy(), want, rtol=1e-11)
    # and it agrees with the mixture's own marginal density
    np.testing.assert_allclose(
        m.marginal(xi).log_density(torch.as_tensor(x)).numpy(), want, rtol=1e-11
    )


def test_linear_experts_match_the_textbook_conditional_gaussian() -> None:
    k = 3
    m = _mixture(k, 6, seed=9)
    _, mu, cov = _np(m)
    xi, yi = [0, 1, 2], [3, 5]
    gmr = GMR(m, xi)
    mean_y, gain, cond = (t.numpy() for t in gmr.linear_experts(yi))
    x = np.random.default_rng(10).normal(size=(4, 3))
    for i in range(k):
        sxx = cov[i][np.ix_(xi, xi)]
        syx = cov[i][np.ix_(yi, xi)]
        syy = cov[i][np.ix_(yi, yi)]
        np.testing.assert_allclose(mean_y[i], mu[i, yi], rtol=0, atol=0)
        np.testing.assert_allclose(gain[i], syx @ np.linalg.inv(sxx), rtol=1e-10, atol=1e-12)
        np.testing.assert_allclose(
            cond[i], syy - syx @ np.linalg.inv(sxx) @ syx.T, rtol=1e-10, atol=1e-12
        )
        # the expert's mean at x is the per-component conditional mean GMR averages
        for j, y in enumerate(yi):
            np.testing.assert_allclose(
                mean_y[i, j] + (x - mu[i, xi]) @ gain[i, j],
                _conditional_mean(mu[i], cov[i], xi, y, x),
                rtol=1e-10,
                atol=1e-12,
            )
    assert np.all(np.linalg.eigvalsh(cond) > 0)
