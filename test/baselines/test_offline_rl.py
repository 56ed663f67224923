"""
d3rlpy baselines as `poem fit` runs.

Complete run directory, actor.pt2 = d3rlpy's greedy policy, seeded.
"""

from __future__ import annotations

import json
from pathlib import Path
import sys

from node_helpers import exported
import numpy as np
from poem_ros.baselines.offline_rl import BaselineError, require_d3rlpy
from poem_ros.baselines.settings import OFFLINE_RL
from poem_ros.envs.generators import generate
from poem_ros.learn.actor_gate import load_run_actor
from poem_ros.learn.objective import state_map_of
from poem_ros.learn.run import fit_run
from poem_ros.settings import load_setup
import pytest
from tiny_lqr import LQR
import torch

TINY = {'baselines': {'steps': 20, 'steps_per_epoch': 10}}


@pytest.fixture(scope='module')
def pendulum():
    pytest.importorskip('d3rlpy')
    torch.set_num_threads(1)
    cfg = load_setup(None, overrides=TINY)
    return cfg, generate(cfg, grid=[6, 6, 3], seed=0)


def _states(n: int) -> np.ndarray:
    rng = np.random.default_rng(3)
    return np.c_[rng.uniform(-np.pi, np.pi, n), rng.uniform(-8, 8, n)]


@pytest.mark.parametrize('method', OFFLINE_RL)
def test_baseline_run_exports_the_greedy_policy(tmp_path: Path, pendulum, method: str) -> None:
    import d3rlpy
    cfg, data = pendulum
    cfg = cfg.override({'method': method})
    summary = fit_run(cfg, data, tmp_path / 'run', seed=0)
    run = tmp_path / 'run'
    assert sorted(p.name for p in run.iterdir() if 'tfevents' not in p.name) == [
        'actor.onnx',
        'actor.pt2',
        'actor.state.pt',
        'config.yaml',
        'd3rlpy.d3',
        'gate_states.npz',
        'metrics.jsonl',
        'summary.json',
        'support.npz',
    ]
    assert not (tmp_path / 'run.partial').exists()
    assert summary['method'] == method and summary['iterations'] == 20 and summary['j_hat'] is None
    assert summary['transitions'] == len(data) and summary['d3rlpy_episodes'] == len(data)
    assert summary['model_size'] > 0 and summary['model_size_unit'] == 'parameters'
    assert 'components' not in summary
    assert (
        [json.loads(r)['iteration'] for r in (run / 'metrics.jsonl').read_text().splitlines()]
        == [10, 20]
    )
    states = _states(64)
    ours = exported(run / 'actor.pt2')(torch.as_tensor(states)).detach().numpy()
    algo = d3rlpy.load_learnable(str(run / 'd3rlpy.d3'))
    obs = state_map_of(cfg).forward(torch.as_tensor(states)).numpy().astype(np.float32)
    np.testing.assert_allclose(ours, algo.predict(obs), rtol=1e-5, atol=1e-5)
    assert ours.dtype == np.float64 and np.all(np.abs(ours) <= 2.0 + 1e-6)
    rebuilt, _ = load_run_actor(run)  # weights only, hash checked: what a policy server serves
    np.testing.assert_array_equal(rebuilt(torch.as_tensor(states)).detach().numpy(), ours)


def test_same_seed_same_policy_other_seed_another(tmp_path: Path, pendulum) -> None:
    cfg, data = pendulum
    cfg = cfg.override({'method': 'bc'})
    actions = []
    for i, seed in enumerate((0, 0, 1)):
        fit_run(cfg, data, tmp_path / f'run{i}', seed=seed)
        actions.append(
            exported(tmp_path / f'run{i}' / 'actor.pt2')(torch.as_tensor(_states(16))).detach()
        )
    torch.testing.assert_close(actions[0], actions[1], rtol=0, atol=0)
    assert not torch.allclose(actions[0], actions[2])


def test_unbounded_actions_are_scaled_by_the_data_range(tmp_path: Path) -> None:
    pytest.importorskip('d3rlpy')
    cfg = load_setup(None, overrides={**LQR, **TINY, 'method': 'td3bc'})
    data = generate(cfg, episodes=8, steps=6, seed=0)
    summary = fit_run(cfg, data, tmp_path / 'run', seed=0)
    assert summary['d3rlpy_episodes'] == 8
    actions = exported(tmp_path / 'run' / 'actor.pt2')(torch.zeros(5, 2, dtype=torch.float64))
    lo, hi = data.actions.min(axis=0), data.actions.max(axis=0)
    assert actions.shape == (5, 2) and np.all(actions.detach().numpy() >= lo - 1e-5)
    assert np.all(actions.detach().numpy() <= hi + 1e-5)


def test_missing_d3rlpy_names_the_extra(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setitem(sys.modules, 'd3rlpy', None)
    with pytest.raises(BaselineError, match=r'poem_ros\[baselines\]'):
        require_d3rlpy()
