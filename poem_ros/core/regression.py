"""
Gaussian mixture regression: the feature vector ε(x) and the χ vectors of docs/method.md §4.

ε(x) = [resp_1 … resp_k, resp_1 (x−µ_1)ᵀΣ_1⁻¹, …, resp_k (x−µ_k)ᵀΣ_k⁻¹], so E[y | x] = ε(x)ᵀ χ_y
with χ_y = [µ_1^y … µ_k^y, Σ_1^{x,y} … Σ_k^{x,y}]. Responsibilities are computed in log space.
"""

from __future__ import annotations

import math

from poem_ros.core.mixture import Mixture
import torch

__all__ = ['GMR']


class GMR:
    """Regression of any target column on the input columns ``x_index`` of a joint mixture."""

    def __init__(self, mixture: Mixture, x_index: list[int]) -> None:
        """Precompute the input blocks' Cholesky factors, precisions and log-normalisers."""
        self.mixture = mixture
        self.x_index = torch.as_tensor(x_index, dtype=torch.long)
        self.k = mixture.k
        self.d = len(x_index)
        self.mu_x = mixture.means[:, self.x_index]
        sxx = mixture.covariances[:, self.x_index][:, :, self.x_index]
        chol = torch.linalg.cholesky(sxx)
        eye = torch.eye(self.d, dtype=torch.float64).expand(self.k, self.d, self.d)
        self.precision = torch.cholesky_solve(eye, chol)
        self.log_norm = (
            torch.log(mixture.weights)
            - torch.log(torch.diagonal(chol, dim1=1, dim2=2)).sum(1)
            - 0.5 * self.d * math.log(2 * math.pi)
        )

    @property
    def feature_dim(self) -> int:
        """(1 + d) k."""
        return (1 + self.d) * self.k

    def log_responsibilities(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Return log resp (n, k) and the whitened offsets (x−µ_i)ᵀΣ_i⁻¹ (n, k, d)."""
        diff = x.unsqueeze(1) - self.mu_x
        prec_diff = torch.einsum('nkd,kde->nke', diff, self.precision)
        logp = self.log_norm - 0.5 * (prec_diff * diff).sum(-1)
        return logp - torch.logsumexp(logp, dim=1, keepdim=True), prec_diff

    def log_marginal(self, x: torch.Tensor) -> torch.Tensor:
        """
        Return log p(x) under the input marginal.

        The mixture's density where the policy goes.
        """
        diff = x.unsqueeze(1) - self.mu_x
        maha = torch.einsum('nkd,kde,nke->nk', diff, self.precision, diff)
        return torch.logsumexp(self.log_norm - 0.5 * maha, dim=1)

    def features(self, x: torch.Tensor) -> torch.Tensor:
        """ε(x) for rows of x (n, d) in standardised input coordinates: (n, (1+d)k)."""
        log_resp, prec_diff = self.log_responsibilities(x)
        resp = torch.exp(log_resp)
        lin = (resp.unsqueeze(-1) * prec_diff).reshape(x.shape[0], self.k * self.d)
        return torch.cat([resp, lin], dim=1)

    def chi(self, y_index: int) -> torch.Tensor:
        """χ_y for a target column of the joint: E[y | x] = ε(x)ᵀ χ_y (standardised units)."""
        mu_y = self.mixture.means[:, y_index]
        sxy = self.mixture.covariances[:, self.x_index, y_index]
        return torch.cat([mu_y, sxy.reshape(-1)])

    def predict(self, x: torch.Tensor, y_index: int) -> torch.Tensor:
        """E[y | x] for rows of x."""
        return self.features(x) @ self.chi(y_index)

    def linear_experts(
        self, y_index: list[int]
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """
        Per-component linear dynamics y | x, i ~ N(µ_i^y + G_i (x − µ_i^x), C_i).

        µ^y, G, C.
        """
        yi = torch.as_tensor(y_index, dtype=torch.long)
        cov = self.mixture.covariances
        syx = cov[:, yi][:, :, self.x_index]
        gain = syx @ self.precision
        cond = cov[:, yi][:, :, yi] - gain @ syx.transpose(1, 2)
        cond = 0.5 * (cond + cond.transpose(1, 2))
        return self.mixture.means[:, yi], gain, cond
