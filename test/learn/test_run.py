"""
The one job `poem fit` and the learner share.

Guards wired in, atomic run dir, resume, every estimator.
"""

from __future__ import annotations

import errno
import hashlib
import json
import os
from pathlib import Path

from node_helpers import Payload
import numpy as np
from poem_ros.envs.generators import generate
from poem_ros.errors import RunError
from poem_ros.learn.estimators import build_objective
from poem_ros.learn.objective import bootstrap_episodes
from poem_ros.learn.onnx_actor import OnnxActor
from poem_ros.learn.run import fit_run
from poem_ros.learn.run_dirs import locked, unfinished_runs
from poem_ros.settings import load_setup
import pytest
from tiny_lqr import LQR
import torch

OVERRIDES = {**LQR, 'mixture': {'components': [4]},
             'transition': {'integral': 'unscented', 'support': 50},
             'optimizer': {'iterations': 6, 'checkpoint_every': 2},
             'guard': {'ensemble': 2, 'pessimism': 1.0, 'holdout_fraction': 0.3, 'eval_every': 2,
                       'density_weight': 1.0}}


@pytest.fixture(scope='module')
def setup():
    torch.set_num_threads(1)
    cfg = load_setup(None, overrides=OVERRIDES)
    return cfg, generate(cfg, episodes=40, steps=6, seed=0)


def test_guarded_fit_writes_a_complete_run(tmp_path: Path, setup) -> None:
    cfg, data = setup
    summary = fit_run(cfg, data, tmp_path / 'run', seed=0)
    run = tmp_path / 'run'
    assert sorted(p.name for p in run.iterdir() if 'tfevents' not in p.name) == [
        'actor.onnx',
        'actor.pt2',
        'actor.state.pt',
        'config.yaml',
        'gate_states.npz',
        'metrics.jsonl',
        'mixture.npz',
        'summary.json',
        'support.npz',
    ]
    assert not (tmp_path / 'run.partial').exists()
    assert summary['ensemble'] == 2 and summary['selected_by'] == 'holdout'
    assert summary['selected_iteration'] % 2 == 0
    rows = [json.loads(line) for line in (run / 'metrics.jsonl').read_text().splitlines()]
    assert [r['iteration'] for r in rows] == list(range(6))
    assert all(len(r['j_members']) == 2 for r in rows)
    assert json.loads((run / 'summary.json').read_text()) == json.loads(json.dumps(summary))
    onnx = (run / 'actor.onnx').read_bytes()
    assert summary['files']['actor.onnx'] == hashlib.sha256(onnx).hexdigest()
    assert OnnxActor(onnx, run).contract.files['actor.state.pt'] == summary['files'][
        'actor.state.pt']
    with pytest.raises(RunError, match='exists already'):
        fit_run(cfg, data, run, seed=0)


def test_dirichlet_k_is_chosen_once_and_shared_by_the_ensemble(setup) -> None:
    cfg, data = setup
    cfg = load_setup(
        None, overrides={**OVERRIDES, 'mixture': {'components': [12], 'select_k': 'dp'}}
    )
    said: list[str] = []
    problem = build_objective(cfg, data, 0, said.append)
    ks = {m.k for m in problem.models}
    assert len(problem.models) == 2 and len(ks) == 1 and 1 < ks.pop() < 12
    assert sum('Dirichlet process' in line for line in said) == 1


def test_interrupted_fit_resumes_to_the_same_result(tmp_path: Path, setup) -> None:
    cfg, data = setup
    calls = {'n': 0}

    def stop_after_four() -> bool:
        calls['n'] += 1
        return calls['n'] > 4

    with pytest.raises(InterruptedError):
        fit_run(cfg, data, tmp_path / 'run', seed=0, should_stop=stop_after_four)
    assert not (tmp_path / 'run').exists()
    assert (tmp_path / 'run.partial' / 'checkpoint.pt').is_file()
    assert not (tmp_path / 'run.partial' / 'summary.json').exists()
    resumed = fit_run(cfg, data, tmp_path / 'run', seed=0)
    straight = fit_run(cfg, data, tmp_path / 'straight', seed=0)
    assert resumed['gain'] == pytest.approx(straight['gain'], rel=1e-12)
    rows = [
        json.loads(line) for line in (tmp_path / 'run' / 'metrics.jsonl').read_text().splitlines()
    ]
    assert [r['iteration'] for r in rows] == list(range(6))


@pytest.mark.parametrize('method', ['nopg', 'semi', 'averager'])
def test_other_methods_write_the_same_run_and_raise_j_hat(
    tmp_path: Path, setup, method: str
) -> None:
    """
    The kernels of NOPG, the semi-gradient and the averager share the optimiser.

    They sit behind the same optimiser and write the same files.
    """
    cfg, data = setup
    cfg = load_setup(
        None,
        overrides={
            **OVERRIDES,
            'method': method,
            'guard': {'holdout_fraction': 0.0},
            'optimizer': {'iterations': 15, 'lr': 0.02},
            'nopg': {'cv_bandwidths': 8, 'action_bandwidth_factor': 1.0},
            'averager': {
                'components': [4],
                'centres': 40,
                'distil_steps': 0,
                'input_guard': 'never',
            },
        },
    )
    summary = fit_run(cfg, data, tmp_path / method, seed=0)
    names = {p.name for p in (tmp_path / method).iterdir()}
    assert {'actor.pt2', 'actor.state.pt', 'config.yaml', 'metrics.jsonl', 'summary.json'} <= names
    assert ('kernels.npz' in names) == (method == 'nopg') and ('mixture.npz' in names) == (
        method == 'semi'
    )
    assert ('averager.npz' in names) == (method == 'averager')
    assert summary['method'] == method
    assert summary['model_size'] == (len(data) if method == 'nopg' else 4)
    assert summary['model_size_unit'] == ('kernels' if method == 'nopg' else 'components')
    assert summary.get('components') == (None if method == 'nopg' else 4)
    rows = [
        json.loads(line) for line in (tmp_path / method / 'metrics.jsonl').read_text().splitlines()
    ]
    assert rows[-1]['j_hat'] > rows[0]['j_hat']


def test_bootstrap_draws_whole_episodes_with_replacement(setup) -> None:
    _, data = setup
    a, b = bootstrap_episodes(data, 3), bootstrap_episodes(data, 3)
    assert np.array_equal(a.states, b.states) and not np.array_equal(
        a.states, bootstrap_episodes(data, 4).states
    )
    n = np.unique(data.episodes).size
    assert np.array_equal(np.unique(a.episodes), np.arange(n)) and np.all(np.diff(a.episodes) >= 0)
    source = {data.states[data.episodes == e].tobytes(): e for e in np.unique(data.episodes)}
    drawn = [
        source[a.states[a.episodes == e].tobytes()] for e in range(n)
    ]  # every copy is one logged episode
    assert len(set(drawn)) < n  # with replacement: some episodes twice, some not at all
    for e, src in zip(range(n), drawn):
        assert np.array_equal(a.rewards[a.episodes == e], data.rewards[data.episodes == src])


def test_bootstrap_ensemble_fits_each_member_on_its_own_resample(setup) -> None:
    _, data = setup

    def problem(log=lambda _: None, **guard):
        over = {**OVERRIDES, 'guard': {**OVERRIDES['guard'], 'holdout_fraction': 0.0, **guard}}
        return build_objective(load_setup(None, overrides=over), data, 0, log)

    said: list[str] = []
    boot, seeds = problem(said.append, ensemble_data='bootstrap'), problem()
    assert sum('bootstrap resample' in line for line in said) == 2
    for b, s in zip(
        boot.models, seeds.models
    ):  # same seeds, other data: other mixtures, other standardisation
        assert not torch.allclose(b.scaler.mean, s.scaler.mean)
    single, alone = problem(ensemble=1, ensemble_data='bootstrap'), problem(ensemble=1)
    assert torch.equal(
        single.models[0].mixture.means, alone.models[0].mixture.means
    )  # one member: all the data


def test_a_second_fit_into_the_same_place_is_refused_at_once(tmp_path: Path, setup) -> None:
    cfg, data = setup
    with locked(tmp_path / 'run.partial'):
        with pytest.raises(RunError, match='in use by another fit'):
            fit_run(cfg, data, tmp_path / 'run', seed=0)
    assert not (tmp_path / 'run').exists()
    fit_run(cfg, data, tmp_path / 'run', seed=0)
    assert sorted(p.name for p in (tmp_path / 'run').iterdir() if 'tfevents' not in p.name) == [
        'actor.onnx',
        'actor.pt2',
        'actor.state.pt',
        'config.yaml',
        'gate_states.npz',
        'metrics.jsonl',
        'mixture.npz',
        'summary.json',
        'support.npz',
    ]


def _interrupted(cfg, data, out: Path) -> None:
    """Leave a checkpoint in OUT.partial: stop the fit after a few iterations."""
    calls = {'n': 0}

    def stop() -> bool:
        calls['n'] += 1
        return calls['n'] > 4

    with pytest.raises(InterruptedError):
        fit_run(cfg, data, out, seed=0, should_stop=stop)
    assert (out.with_name(out.name + '.partial') / 'checkpoint.pt').is_file()


def test_resuming_after_the_config_changed_is_refused_unless_restarted(
    tmp_path: Path, setup
) -> None:
    cfg, data = setup
    _interrupted(cfg, data, tmp_path / 'run')
    other = cfg.override({'optimizer': {'lr': 0.5}})
    with pytest.raises(RunError, match='checkpoint of another fit'):
        fit_run(other, data, tmp_path / 'run', seed=0)
    with pytest.raises(RunError, match='checkpoint of another fit'):
        fit_run(cfg, data, tmp_path / 'run', seed=1)
    restarted = fit_run(other, data, tmp_path / 'run', seed=0, restart=True)
    straight = fit_run(other, data, tmp_path / 'straight', seed=0)
    assert restarted['gain'] == straight['gain']
    rows = [
        json.loads(line) for line in (tmp_path / 'run' / 'metrics.jsonl').read_text().splitlines()
    ]
    assert (
        {r['lr'] for r in rows if not r.get('rejected')}
        <= {0.5, 0.25, 0.125}
    )  # the new lr, not Adam's saved one


def test_a_planted_pickle_checkpoint_runs_nothing(tmp_path: Path, setup) -> None:
    cfg, data = setup
    partial, marker = tmp_path / 'run.partial', tmp_path / 'marker'
    partial.mkdir()
    torch.save({'actor': Payload(marker)}, partial / 'checkpoint.pt')
    with pytest.raises(RunError, match='cannot be resumed from'):
        fit_run(cfg, data, tmp_path / 'run', seed=0)
    assert (
        not marker.exists() and (partial / 'checkpoint.pt').is_file()
    )  # refused, nothing run, nothing deleted


@pytest.mark.slow
@pytest.mark.parametrize('seed', [0, 1, 2])
def test_the_shipped_double_pendulum_config_balances_from_demonstrations(tmp_path, seed) -> None:
    """
    Averager POEM with the shipped config keeps the double pendulum up from every seed.

    20 noisy demonstrations of the LQR expert; three gymnasium-seeded episodes of 300 steps, all
    survived (doing nothing falls after about 9 steps).
    """
    from poem_ros.report.evaluation import evaluate_run
    from poem_ros.settings import packaged_config

    torch.set_num_threads(1)
    cfg = load_setup(
        packaged_config('inverted_double_pendulum.yaml'),
        overrides={'evaluate': {'gym_episodes': 3, 'gym_steps': 300}},
    )
    data = generate(cfg, episodes=20, steps=200, behavior='noisy-energy', seed=0)
    fit_run(cfg, data, tmp_path / 'run', seed)
    assert evaluate_run(tmp_path / 'run', cfg)['mean_length'] == 300.0


@pytest.mark.parametrize('code, cause', [
    (errno.ENOSPC, 'the disk is full (No space left on device'),
    (errno.EROFS, 'the file system is read-only (Read-only file system'),
])
def test_a_run_the_disk_refuses_is_one_line_naming_the_directory_and_the_cause(
    tmp_path: Path, setup, monkeypatch, code: int, cause: str
) -> None:
    cfg, data = setup
    runs = tmp_path / 'runs'
    real = Path.write_bytes

    def refused(self: Path, payload: bytes) -> int:
        if runs in self.parents:
            raise OSError(code, os.strerror(code))
        return real(self, payload)

    monkeypatch.setattr(Path, 'write_bytes', refused)
    with pytest.raises(RunError) as caught:
        fit_run(cfg, data, runs / 'run', seed=0)
    assert str(caught.value) == (
        f'cannot write the run into {runs}: {cause}, config.yaml); what was written stays in'
        f' {runs / "run.partial"}'
    )
    assert not (runs / 'run').exists() and not list(runs.rglob('.*.tmp'))


def test_unfinished_runs_are_named_with_the_identity_of_their_checkpoint(
    tmp_path: Path, setup
) -> None:
    from poem_ros.learn.estimators import fit_identity
    cfg, data = setup
    _interrupted(cfg, data, tmp_path / 'run_0000')
    (tmp_path / 'run_0001.partial').mkdir()
    (tmp_path / 'run_0002.partial').mkdir()
    (tmp_path / 'run_0002.partial' / 'config.yaml').write_text('system: {}')
    (tmp_path / 'run_0003.partial').mkdir()
    (tmp_path / 'run_0003.partial' / 'checkpoint.pt').write_bytes(b'not a checkpoint')
    (tmp_path / 'run_0004').mkdir()  # a finished run is not one of them
    with locked(tmp_path / 'run_0005.partial'):
        found = unfinished_runs(tmp_path)
    assert [u.run.name for u in found] == [f'run_000{i}' for i in (0, 1, 2, 3, 5)]
    assert [u.state for u in found[:3]] == [
        'checkpoint of iteration 4', 'empty', 'no checkpoint: nothing to resume'
    ]
    assert found[3].state.startswith('checkpoint unreadable: ')
    assert found[4].state == f'in use by another fit, pid {os.getpid()}' and found[4].in_use
    assert found[0].identity == fit_identity(cfg, data, 0)
    assert [u.identity for u in found[1:]] == [None] * 4
    assert found[0].describe() == f'{tmp_path / "run_0000.partial"} (checkpoint of iteration 4)'
    assert unfinished_runs(tmp_path / 'absent') == []
