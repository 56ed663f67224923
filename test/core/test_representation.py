"""The state map (angles, dropped translations) and the standardiser."""

from __future__ import annotations

from poem_ros.core.representation import Standardizer, StateMap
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


def test_a_dropped_entry_is_left_out_and_comes_back_as_zero() -> None:
    sm = StateMap(4, angles=(2,), dropped=(0,))
    x = torch.tensor([[7.0, 0.5, 0.3, -1.0], [-40.0, 0.1, -2.0, 2.0]], dtype=torch.float64)
    z = sm.forward(x)
    assert sm.model_dim == 4 and z.shape == (2, 4)
    torch.testing.assert_close(z[:, 0], x[:, 1])
    torch.testing.assert_close(z[:, 1:3], torch.stack([x[:, 2].cos(), x[:, 2].sin()], dim=1))
    back = sm.inverse(z)
    assert torch.equal(back[:, 0], torch.zeros(2, dtype=torch.float64))
    torch.testing.assert_close(back[:, 1:], x[:, 1:], rtol=0, atol=1e-12)
    assert StateMap.from_dict(sm.to_dict()) == sm
    assert StateMap.from_dict({'state_dim': 2, 'angles': [1]}) == StateMap(2, (1,))
