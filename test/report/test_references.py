"""The references an arm's actor is measured against, and `poem evaluate --references`."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
from poem_cli import poem_here
from poem_ros.envs.generators import generate
from poem_ros.envs.systems import make_system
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


def _independent_lqr(setup, r_scale: float):
    """
    Return an LQR of the arm written here from MuJoCo's own calls, not the project's expert.

    The hold from mj_inverse (qacc 0 at the target at rest, divided by each motor's gear), the
    linearisation by central differences of mj_step on a fresh MjData, the gain from scipy.
    """
    import mujoco
    from scipy.linalg import solve_discrete_are
    system = make_system(setup)
    p, task = system.params, system.params.quadratic
    model = mujoco.MjModel.from_xml_path(str(p.path))
    data = mujoco.MjData(model)
    n = len(p.joints)
    x0 = np.concatenate([np.asarray(task.target)[:n], np.zeros(n)])
    data.qpos[p.qpos_at], data.qvel[:], data.qacc[:] = x0[:n], 0.0, 0.0
    mujoco.mj_inverse(model, data)
    joint_of = model.actuator_trnid[:, 0]
    u0 = data.qfrc_inverse[model.jnt_dofadr[joint_of]] / model.actuator_gear[:, 0]

    def step(x: np.ndarray, u: np.ndarray) -> np.ndarray:
        mujoco.mj_resetData(model, data)
        data.qpos[p.qpos_at], data.qvel[p.qvel_at], data.ctrl[:] = x[:n], x[n:], u
        mujoco.mj_step(model, data, nstep=p.frame_skip)
        return np.concatenate([data.qpos[p.qpos_at], data.qvel[p.qvel_at]])

    eps = 1e-6
    a = np.stack([(step(x0 + e, u0) - step(x0 - e, u0)) / (2 * eps)
                  for e in eps * np.eye(2 * n)], axis=1)
    b = np.stack([(step(x0, u0 + e) - step(x0, u0 - e)) / (2 * eps)
                  for e in eps * np.eye(len(u0))], axis=1)
    q, r = np.diag(task.state_weights), r_scale * np.diag(task.action_weights)
    pp = solve_discrete_are(a, b, q, r)
    gain = np.linalg.solve(r + b.T @ pp @ b, b.T @ pp @ a)
    return lambda s: system.clip_actions(u0 - (np.asarray(s).reshape(-1, 2 * n) - x0) @ gain.T)


def test_the_lqr_reference_agrees_with_one_written_from_mujocos_own_calls() -> None:
    setup = arm_setup('arm3', 'random').override({'evaluate': {'gym_episodes': 6}})
    refs = references(setup)
    system = make_system(setup)
    mine = system.evaluate(_independent_lqr(setup, refs['lqr_r_scale']))
    assert mine[system.score()] == pytest.approx(refs['lqr'], rel=1e-4)   # issue: 5 %
