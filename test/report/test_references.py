"""The references an arm's actor is measured against, and `poem evaluate --references`."""

from __future__ import annotations

import json
from pathlib import Path

from poem_cli import poem_here
from poem_ros.envs.generators import generate
from poem_ros.errors import UsageError
from poem_ros.learn.run import fit_run
from poem_ros.report.arms import arm_setup
from poem_ros.report.references import references
from poem_ros.schema import dump_config
from poem_ros.settings import load_setup, packaged_config
import pytest

pytest.importorskip('mujoco')

_SMALL = {'data': {'episodes': 6}, 'evaluate': {'gym_episodes': 3},
          'rollout': {'components': [1], 'lqr_starts': 1}, 'optimizer': {'iterations': 2}}


def test_the_references_order_zero_below_the_lqr() -> None:
    setup = arm_setup('arm7', 'random').override({'evaluate': {'gym_episodes': 3}})
    refs = references(setup)
    assert refs['zero'] < 5 * refs['lqr'] < 0
    assert refs['lqr'] >= refs['expert'] and refs['lqr_r_scale'] in (1.0, 10.0, 100.0)


def test_a_system_without_an_lqr_to_linearise_is_refused_in_one_line() -> None:
    with pytest.raises(UsageError, match='system.task quadratic'):
        references(load_setup(packaged_config('pendulum.yaml')))


def test_evaluate_references_sets_the_actor_beside_them_on_the_same_starts(
        tmp_path: Path) -> None:
    setup = arm_setup('reacher', 'random').override(_SMALL)
    run = tmp_path / 'run'
    fit_run(setup, generate(setup, seed=0), run, 0)
    config = tmp_path / 'reacher.yaml'
    config.write_text(dump_config(setup))
    done = poem_here(tmp_path, 'evaluate', run, '--config', config, '--references', '--json')
    assert done.returncode == 0, done.stderr
    figures = json.loads(done.stdout)
    assert figures['references'] == pytest.approx(references(setup), rel=1e-9)
    assert figures['cost_ratio_lqr'] == pytest.approx(
        figures['gym_mean_50'] / figures['references']['lqr'], rel=1e-12)
