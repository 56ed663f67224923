"""The standardiser: near-constant columns (relative to the widest) keep unit scale."""

from __future__ import annotations

from poem_ros.core.representation import Standardizer
import torch


def test_a_column_that_only_jitters_is_not_blown_up_to_unit_variance() -> None:
    g = torch.Generator().manual_seed(0)
    x = torch.stack([torch.randn(500, generator=g, dtype=torch.float64),
                     3e-7 * torch.randn(500, generator=g, dtype=torch.float64),
                     torch.full((500,), 2.0, dtype=torch.float64)], dim=1)
    scale = Standardizer.fit(x)
    assert scale.std[1] == 1.0 and scale.std[2] == 1.0
    assert abs(float(scale.std[0]) - float(x[:, 0].std())) < 1e-12
    assert float(scale(x)[:, 1].abs().max()) < 1e-5
    again = Standardizer(scale.mean, scale.std)
    torch.testing.assert_close(again.std, scale.std)
