"""
The rollout method end to end on a shipped arm.

config/robot.yaml's learning sections, a run directory, and the actor judged by MuJoCo rollouts
against the LQR on the true physics.
"""

from __future__ import annotations

import json
from pathlib import Path

from poem_ros.envs.generators import generate
from poem_ros.envs.systems import make_system
from poem_ros.learn.run import fit_run
from poem_ros.report.arms import arm_setup, references
from poem_ros.report.evaluation import evaluate_run
import pytest

pytest.importorskip('mujoco')


@pytest.fixture(scope='module')
def arm3(tmp_path_factory):
    setup = arm_setup('arm3', 'random').override({
        'data': {'episodes': 20, 'steps': 100},
        'evaluate': {'gym_episodes': 6},
        'rollout': {'components': [1, 3], 'lqr_starts': 2},
        'optimizer': {'iterations': 5},
    })
    data = generate(setup, seed=0)
    run = tmp_path_factory.mktemp('rollout') / 'run'
    lines: list[str] = []
    summary = fit_run(setup, data, run, 0, lines.append)
    return setup, run, summary, lines


def test_a_3_link_arm_from_random_episodes_comes_within_15_percent_of_the_lqr(arm3) -> None:
    setup, run, _, _ = arm3
    system = make_system(setup)
    score = evaluate_run(run, setup)[system.score(setup)]
    refs = references(setup)
    assert refs['zero'] < 50 * refs['lqr']  # zero torque folds the arm down
    assert score >= 1.15 * refs['lqr'], (score, refs)


def test_every_choice_is_logged_and_kept(arm3) -> None:
    _, run, summary, lines = arm3
    text = '\n'.join(lines)
    for part in ('rollout: k_g', 'rollout: kinematics on', 'R² 1.0000', 'rollout: T 100',
                 'trust region below', 'starts from an LQR'):
        assert part in text, part
    kept = json.loads((Path(run) / 'summary.json').read_text())['rollout']
    assert kept['initialisation']['start'] == 'lqr'
    assert len(kept['initialisation']['candidates_j_hat']) == 2
    assert summary['components'] in (1, 3) and (Path(run) / 'rollout.npz').is_file()


def test_the_same_seed_gives_the_same_actor(arm3, tmp_path: Path) -> None:
    setup, run, summary, _ = arm3
    again = fit_run(setup, generate(setup, seed=0), tmp_path / 'again', 0)
    assert again['j_hat'] == pytest.approx(summary['j_hat'], rel=1e-12)  # threaded BLAS sums
    assert again['gain'] == pytest.approx(summary['gain'], rel=1e-9, abs=1e-12)
