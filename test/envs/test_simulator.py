"""EpisodeSim: episodes, flags, the transition log; check_command refuses bad commands."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from poem_ros.envs.pendulum import pendulum_step, PendulumParams
from poem_ros.envs.simulator import check_command, EpisodeSim
from poem_ros.envs.systems import make_system
from poem_ros.settings import load_setup, Setup
import pytest

LQR_YAML = Path(__file__).resolve().parents[2] / 'config' / 'lqr.yaml'


def _sim(cfg: Setup, log: bool = False) -> EpisodeSim:
    """Return the sim node's EpisodeSim of a config: its system, sim.seed, sim.terminate_above."""
    return EpisodeSim(make_system(cfg), cfg.sim.seed, cfg.sim.terminate_above, log=log)


def test_episodes_step_like_the_pendulum_and_truncate() -> None:
    cfg = load_setup(overrides={'system': {'episode_steps': 3}})
    sim = _sim(cfg, log=True)
    s = sim.reset()
    assert np.array_equal(s, [np.pi, 0.0]) and sim.running
    flags = []
    for u in (1.0, -3.0, 0.5):
        expected, r = pendulum_step(PendulumParams(), s.reshape(1, 2), np.array([[u]]))
        step = sim.step(np.array([u]))
        assert np.array_equal(step.state, expected[0]) and step.reward == r[0]
        assert step.action[0] == np.clip(u, -2.0, 2.0)
        flags.append(step.truncated)
        s = step.state
    assert flags == [False, False, True] and not sim.running
    assert sim.time_ns() == 150_000_000
    tr = sim.transitions()
    assert (
        len(tr) == 3 and tr.truncated.tolist() == [False, False, True] and not tr.terminated.any()
    )
    with pytest.raises(RuntimeError, match='reset'):
        sim.step(np.array([0.0]))


def test_uniform_starts_are_seeded_and_end_marks_truncated(tmp_path) -> None:
    cfg = load_setup(
        overrides={
            'initial_state': {'kind': 'uniform', 'low': [-1.0, -2.0], 'high': [1.0, 2.0]},
            'sim': {'seed': 4},
        }
    )
    a, b = _sim(cfg, log=True), _sim(cfg)
    starts = [a.reset() for _ in range(3)]
    assert all(np.array_equal(x, b.reset()) for x in starts)
    assert all(-1 <= x[0] <= 1 and -2 <= x[1] <= 2 for x in starts)
    a.step(np.array([0.0]))
    a.end()
    a.save_log(tmp_path / 'log.npz')
    log = np.load(tmp_path / 'log.npz')
    assert log['truncated'].tolist() == [True] and log['episodes'].tolist() == [2]


def test_lqr_terminates_when_the_state_leaves_the_bound() -> None:
    cfg = load_setup(
        LQR_YAML,
        overrides={
            'sim': {'terminate_above': 1.5},
            'initial_state': {'kind': 'fixed', 'value': [1.0, 1.0]},
        },
    )
    sim = _sim(cfg)
    sim.reset()
    step = sim.step(np.zeros(2))
    assert step.terminated and not step.truncated


@pytest.mark.parametrize(
    'values, why', [([1.0, 2.0], '2 value'), ([float('nan')], 'NaN'), ([], '0 value')]
)
def test_check_command_refuses(values, why) -> None:
    system = _sim(load_setup()).system
    action, reason = check_command(values, system)
    assert action is None and why in reason


def test_check_command_clamps() -> None:
    system = _sim(load_setup()).system
    action, reason = check_command([5.0], system)
    assert action.tolist() == [2.0] and reason == ''
