"""
`poem fit --judge`: every candidate actor of a fit by Ĵ and by the true system, and their ranks.

A small reacher fit of the rollout method: its LQR starts, iterates and kept actor each get a Ĵ
and a true return, the kept actor's truth is what `poem evaluate` says of the run, and a system
without a simulator, or a method without Ĵ, is refused before anything is fitted.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from poem_ros.envs.generators import generate
from poem_ros.errors import UsageError
from poem_ros.learn.judge import judge_iterations
from poem_ros.learn.run import fit_run
from poem_ros.report.arms import arm_setup
from poem_ros.report.evaluation import evaluate_run
from poem_ros.report.references import references
from poem_ros.settings import load_setup, packaged_config
import pytest

pytest.importorskip('mujoco')

_SMALL = {
    'data': {'episodes': 10},
    'evaluate': {'gym_episodes': 4},
    'rollout': {'components': [1], 'lqr_starts': 2, 'ensemble': 2},
    'optimizer': {'iterations': 4},
}


@pytest.fixture(scope='module')
def judged(tmp_path_factory):
    setup = arm_setup('reacher', 'random').override(_SMALL)
    run = tmp_path_factory.mktemp('judge') / 'run'
    lines: list[str] = []
    summary = fit_run(setup, generate(setup, seed=0), run, 0, lines.append, judge=True)
    return setup, run, summary, lines


def test_every_candidate_has_its_j_hat_and_its_truth(judged) -> None:
    _, _, summary, lines = judged
    judge = summary['judge']
    labels = [c['candidate'] for c in judge['candidates']]
    assert labels[:2] == ['LQR start 1', 'LQR start 2'] or labels[:2] == [
        'LQR start 1 (the start)', 'LQR start 2'] or labels[:2] == [
        'LQR start 1', 'LQR start 2 (the start)']
    assert labels[-1] == 'the actor kept'
    assert [x for x in labels if x.startswith('iterate')] == ['iterate 1', 'iterate 2',
                                                              'iterate 3', 'iterate 4']
    for c in judge['candidates']:
        assert np.isfinite(c['j_hat']) and np.isfinite(c['true_return'])
    assert judge['score'] == 'gym_mean_50'
    assert np.isnan(judge['spearman']) or -1.0 <= judge['spearman'] <= 1.0
    assert sum(line.startswith('judge: ') for line in lines) == len(labels) + 1


def test_the_kept_actors_truth_is_what_poem_evaluate_says(judged) -> None:
    setup, run, summary, _ = judged
    kept = summary['judge']['candidates'][-1]
    assert kept['true_return'] == pytest.approx(evaluate_run(run, setup)['gym_mean_50'],
                                                rel=1e-9)
    assert kept['j_hat'] == pytest.approx(summary['j_hat'], rel=1e-9)
    assert summary['judge']['zero_command'] == pytest.approx(references(setup)['zero'], rel=1e-9)


def test_the_judged_iterates_are_spread_over_the_fit() -> None:
    assert judge_iterations(4) == {0, 1, 2, 3, 4}
    assert judge_iterations(400) == {0, 50, 100, 150, 200, 250, 300, 350, 400}


def test_a_robot_without_a_simulator_is_refused_before_fitting(judged, tmp_path: Path) -> None:
    setup, _, _, _ = judged
    robot = load_setup(packaged_config('robot.yaml'))
    data = generate(setup, seed=1)
    with pytest.raises(UsageError, match='--judge needs a simulator'):
        fit_run(robot, data, tmp_path / 'robot', 0, judge=True)
    assert not (tmp_path / 'robot').exists()


def test_a_method_without_j_hat_is_refused(judged, tmp_path: Path) -> None:
    setup, _, _, _ = judged
    pytest.importorskip('d3rlpy')
    with pytest.raises(UsageError, match='has no Ĵ'):
        fit_run(setup.override({'method': 'bc'}), generate(setup, seed=1), tmp_path / 'bc', 0,
                judge=True)
