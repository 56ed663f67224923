"""The load gate looks where the robot will be: a comb passes the grid, not the logged states."""

from __future__ import annotations

import numpy as np
from poem_ros.envs.generators import generate
from poem_ros.envs.systems import make_system
from poem_ros.errors import ActorError
from poem_ros.learn.actor_gate import check_actor, probe_states
from poem_ros.report.gate import CombActor, gate_figures
from poem_ros.settings import load_setup
import pytest
import torch


class _Swing(torch.nn.Module):
    """A smooth swing-up-like actor: 2 tanh(3 θ̇ cos θ), at its limit on much of the box."""

    def forward(self, s: torch.Tensor) -> torch.Tensor:
        return 2.0 * torch.tanh(3.0 * s[:, 1:2] * torch.cos(s[:, :1]))


@pytest.fixture(scope='module')
def pendulum():
    """Return the pendulum, its box probes and 256 logged (s, s′) pairs of random episodes."""
    cfg = load_setup('config/pendulum.yaml')
    system = make_system(cfg)
    low, high = system.state_box()
    data = generate(cfg.override({'behavior': {'kind': 'random'}}), episodes=4, steps=64, seed=0)
    return cfg, system, probe_states(low, high), (data.states, data.next_states)


def test_a_comb_passes_the_grid_but_not_the_logged_states(pendulum) -> None:
    cfg, system, probes, logged = pendulum
    low, high = system.state_box()
    comb = CombActor(low, high, system.action_high)
    assert check_actor(comb, 'comb', system, probes, 0.95) is comb  # what a grid-only gate did
    figures = gate_figures(comb, system, probes, logged)
    assert figures['grid_at_limit'] == 0.0 and figures['chatter'] == 1.0
    with pytest.raises(ActorError, match='back and forth'):
        check_actor(comb, 'comb', system, probes, 1.0, logged, 0.3)


def test_a_smooth_actor_at_its_limit_often_passes_the_chatter_gate(pendulum) -> None:
    cfg, system, probes, logged = pendulum
    figures = gate_figures(_Swing(), system, probes, logged)
    assert figures['grid_at_limit'] > 0.3 and figures['chatter'] < 0.15
    assert check_actor(_Swing(), 'swing', system, probes, 0.95, logged, 0.3) is not None


def test_saturation_is_checked_on_the_logged_states_too(pendulum) -> None:
    cfg, system, probes, logged = pendulum

    class AtLimitWhereLogged(torch.nn.Module):
        """Zero on the grid's velocities, at the limit between them (where data is)."""

        def forward(self, s: torch.Tensor) -> torch.Tensor:
            v = s[:, 1:2] / 1.6
            return 2.0 * torch.clamp(50.0 * torch.abs(v - torch.round(v)), max=1.0)

    assert check_actor(AtLimitWhereLogged(), 'a', system, probes, 0.5) is not None
    with pytest.raises(ActorError, match='logged states'):
        check_actor(AtLimitWhereLogged(), 'a', system, probes, 0.5, logged, 1.0)
    assert np.isfinite(gate_figures(AtLimitWhereLogged(), system, probes, logged)['chatter'])


def test_bench_gate_reports_a_fitted_run_beside_the_comb(tmp_path) -> None:
    from poem_ros.learn.run import fit_run
    from poem_ros.report.gate import bench_gate, find_runs, gate_table
    torch.set_num_threads(1)
    cfg = load_setup(None, overrides={'method': 'poem', 'mixture': {'components': [4]},
                                      'optimizer': {'iterations': 2}})
    fit_run(cfg, generate(cfg, grid=(6, 6, 3), seed=0), tmp_path / 'runs' / 'run_0000', seed=0)
    rows = bench_gate(find_runs([tmp_path / 'runs']))
    assert [r['method'] for r in rows] == ['poem'] and rows[0]['comb_chatter'] == 1.0
    assert rows[0]['chatter'] < 0.3 and rows[0]['comb_grid_at_limit'] == 0.0
    assert 'run_0000' in gate_table(rows)
