"""
The `poem` command end to end, run as a user runs it: a subprocess of the real entry point.

Everything is tiny (a 6x6x3 pendulum grid, k 4, 3 optimisation steps, 20 x 5 LQR steps) so the
file stays a smoke test of the wiring: files written, JSON keys and shapes, determinism, and
that the exported actor is usable without this package. Each command costs seconds of torch
start-up, so the module runs them all once, in dependent rounds, two at a time; the tests then
check one command's result each.
"""

from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor
import json
import math
import os
from pathlib import Path
import subprocess
import sys
import textwrap

from hang_guard import run_child
import numpy as np
from poem_cli import poem_here
from poem_ros.envs.lqr import linear_gain_of, LQRParams, policy_value_matrix
from poem_ros.report.evaluation import load_actor, numpy_policy
from poem_ros.settings import load_setup
import pytest

ENV = {**os.environ, 'ROS_AUTOMATIC_DISCOVERY_RANGE': 'LOCALHOST'}
GRID_TRANSITIONS = 6 * 6 * 3
RUN_FILES = (
    'config.yaml',
    'mixture.npz',
    'actor.pt2',
    'actor.state.pt',
    'metrics.jsonl',
    'summary.json',
)

PENDULUM_YAML = """\
/**:
  ros__parameters:
    mixture:
      components: [4]
    optimizer:
      iterations: 3
    transition:
      integral: unscented
    evaluate:
      gym_episodes: 2
"""

LQR_YAML = """\
/**:
  ros__parameters:
    system:
      name: lqr
      dt: 1.0
      state_dim: 2
      action_dim: 2
      A: [1.2, 0.0, 0.0, 1.1]
      B: [1.0, 0.0, 0.0, 1.0]
      Q: [0.4, 0.0, 0.0, 0.8]
      R: [1.0, 0.0, 0.0, 1.0]
      episode_steps: 5
    gamma: 0.5
    initial_state:
      kind: uniform
      low: [-1.0, -1.0]
      high: [1.0, 1.0]
    behavior:
      kind: noisy-linear
      gain: [-1.2, 0.0, 0.0, -1.1]
      noise_std: 0.3
    mixture:
      components: [4]
    guard:
      holdout_fraction: 0.0
    policy:
      kind: linear
    optimizer:
      iterations: 3
    evaluate:
      value_grid: 3
"""

# Runs in a fresh interpreter (-I: no cwd or PYTHONPATH on sys.path) that never imports poem_ros.
LOAD_ACTORS = textwrap.dedent("""
    import json, sys
    import numpy as np
    import torch
    states = np.random.default_rng(0).uniform([-np.pi, -8.0], [np.pi, 8.0], size=(5, 2))
    outputs = []
    for path in sys.argv[1:]:
        actor = torch.export.load(path).module()
        with torch.no_grad():
            outputs.append(actor(torch.as_tensor(states, dtype=torch.float64)).numpy().tolist())
    ours = [m for m in sys.modules if m == 'poem_ros' or m.startswith('poem_ros.')]
    print(json.dumps({'outputs': outputs, 'poem_ros_loaded': bool(ours)}))
""")


POEM = [sys.executable, '-m', 'poem_ros.cli.main']
PARALLEL = 2  # commands at once: the machine's two cores, shared


def run(cwd: Path, argv: list[object]) -> subprocess.CompletedProcess[str]:
    """Run a command in cwd and capture its output (killed only if hung)."""
    return run_child([*map(str, argv)], cwd, ENV)


def poem(cwd: Path, *args: object) -> subprocess.CompletedProcess[str]:
    """Run `python -m poem_ros.cli.main ARGS` in cwd."""
    return run(cwd, [*POEM, *args])


def ok(result: subprocess.CompletedProcess[str]) -> subprocess.CompletedProcess[str]:
    """Assert exit 0 (showing stderr otherwise) and pass the result on."""
    assert result.returncode == 0, f'{result.args} exited {result.returncode}:\n{result.stderr}'
    assert 'Traceback' not in result.stderr
    return result


def json_of(result: subprocess.CompletedProcess[str]) -> dict:
    """Return the JSON object a successful `--json` command printed."""
    return json.loads(ok(result).stdout)


def finite(value: object) -> bool:
    """Whether ``value`` is a real, finite number (not a bool)."""
    return isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)


def rounds(work: Path) -> list[dict[str, list[object]]]:
    """
    Return the end-to-end commands by name, in rounds.

    A round needs only what earlier rounds wrote.
    """
    tiny = ['--components', 4, '--iterations', 3, '--quiet']
    fit = [*POEM, 'fit', 'grid', '--config', 'tiny.yaml', '--seed', 0, *tiny]
    actors = [str(work / run / 'actor.pt2') for run in ('run-a', 'run-b')]
    return [
        {
            'generate': [
                *POEM,
                'generate',
                'pendulum',
                '--config',
                'tiny.yaml',
                '--out',
                'grid',
                '--grid',
                '6x6x3',
            ],
            'generate-lqr': [
                *POEM,
                'generate',
                'lqr',
                '--config',
                'lqr.yaml',
                '--out',
                'lqr-bag',
                '--episodes',
                20,
                '--steps',
                5,
                '--behavior',
                'noisy-linear',
            ],
        },
        {
            'fit-a': [*fit, '--out', 'run-a'],
            'fit-b': [*fit, '--out', 'run-b'],
            'fit-lqr': [
                *POEM,
                'fit',
                'lqr-bag',
                '--config',
                'lqr.yaml',
                '--out',
                'lqr-run',
                *tiny,
            ],
            'bench': [*POEM, 'bench', '--config', 'tiny.yaml', '--quick', '--json'],
            'gradcheck': [
                *POEM,
                'gradcheck',
                '--config',
                'lqr.yaml',
                '--data',
                'lqr-bag',
                '--policies',
                3,
                '--json',
            ],
            'value': [*POEM, 'value', '--config', 'lqr.yaml', '--data', 'lqr-bag', '--json'],
            'bag-info': [*POEM, 'bag', 'info', 'grid', '--json'],
            'config-show': [*POEM, 'config', 'show', 'tiny.yaml'],
            'bag-export': [*POEM, 'bag', 'export', 'grid', '--out', 'grid.npz'],
        },
        {
            'evaluate': [*POEM, 'evaluate', 'run-a', '--json', '--plot'],
            'evaluate-lqr': [*POEM, 'evaluate', 'lqr-run', '--json'],
            'value-actor': [
                *POEM,
                'value',
                '--config',
                'lqr.yaml',
                '--data',
                'lqr-bag',
                '--actor',
                'lqr-run',
                '--json',
            ],
            # a fresh interpreter (-I: neither cwd nor PYTHONPATH on sys.path) that never imports
            # poem_ros
            'load-actors': [sys.executable, '-I', '-c', LOAD_ACTORS, *actors],
        },
    ]


@pytest.fixture(scope='module')
def work(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Return the working directory of this module's commands, with the tiny configs written."""
    path = tmp_path_factory.mktemp('cli')
    (path / 'tiny.yaml').write_text(PENDULUM_YAML)
    (path / 'lqr.yaml').write_text(LQR_YAML)
    return path


@pytest.fixture(scope='module')
def results(work: Path) -> dict[str, subprocess.CompletedProcess[str]]:
    """Every end-to-end command run once, round after round, at most PARALLEL at a time."""
    done: dict[str, subprocess.CompletedProcess[str]] = {}
    with ThreadPoolExecutor(PARALLEL) as pool:
        for commands in rounds(work):
            futures = {name: pool.submit(run, work, argv) for name, argv in commands.items()}
            done.update((name, future.result()) for name, future in futures.items())
            if 'generate' in commands:
                ok(done['generate'])
                ok(done['generate-lqr'])
    return done


SUBCOMMANDS = [
    [],
    ['generate'],
    ['fit'],
    ['evaluate'],
    ['value'],
    ['gradcheck'],
    ['bench'],
    ['bag'],
    ['bag', 'info'],
    ['bag', 'export'],
    ['bag', 'recover'],
    ['config'],
    ['config', 'show'],
]


@pytest.mark.parametrize('sub', SUBCOMMANDS, ids=lambda s: ' '.join(s) or 'poem')
def test_help(tmp_path: Path, sub: list[str]) -> None:
    out = ok(poem_here(tmp_path, *sub, '--help'))
    assert out.stdout.startswith(f"usage: {' '.join(['poem', *sub])}")
    assert out.stderr == ''


def test_help_lists_every_subcommand(tmp_path: Path) -> None:
    out = ok(poem(tmp_path, '--help')).stdout
    for name in ('generate', 'fit', 'evaluate', 'value', 'gradcheck', 'bench', 'bag'):
        assert name in out


@pytest.mark.slow
def test_generate_pendulum_grid(results: dict) -> None:
    assert f'wrote {GRID_TRANSITIONS} transitions' in ok(results['generate']).stdout


@pytest.mark.slow
def test_fit_writes_a_finished_run(work: Path, results: dict) -> None:
    ok(results['fit-a'])
    run = work / 'run-a'
    for name in RUN_FILES:
        assert (run / name).is_file(), name
    assert not (work / 'run-a.partial').exists()
    assert not (run / 'checkpoint.pt').exists()
    rows = [json.loads(line) for line in (run / 'metrics.jsonl').read_text().splitlines()]
    assert len(rows) == 3
    for row in rows:
        assert finite(row['j_hat']) and finite(row['grad_norm']) and finite(row['seconds'])
    summary = json.loads((run / 'summary.json').read_text())
    assert summary['components'] == 4 and summary['iterations'] == 3
    assert summary['transitions'] == GRID_TRANSITIONS and finite(summary['j_hat'])


@pytest.mark.slow
def test_evaluate_pendulum_json(work: Path, results: dict) -> None:
    out = json_of(results['evaluate'])
    assert finite(out['hanging_down_500']) and finite(out['gym_mean_200'])
    plot = work / out['plot']
    assert plot.name == 'evaluation.png' and plot.read_bytes()[:8] == b'\x89PNG\r\n\x1a\n'


@pytest.mark.slow
def test_same_seed_gives_the_same_actor(work: Path, results: dict) -> None:
    ok(results['fit-a'])
    ok(results['fit-b'])
    a, b = json_of(results['load-actors'])['outputs']
    assert np.array_equal(np.array(a), np.array(b))
    j_a, j_b = (
        json.loads((work / run / 'summary.json').read_text())['j_hat']
        for run in ('run-a', 'run-b')
    )
    assert j_a == j_b


@pytest.mark.slow
def test_exported_actor_runs_without_poem_ros(results: dict) -> None:
    out = json_of(results['load-actors'])
    assert out['poem_ros_loaded'] is False
    u = np.array(out['outputs'][0])
    assert u.shape == (5, 1)
    assert np.all(np.isfinite(u)) and np.all(np.abs(u) <= 2.0)


@pytest.mark.slow
def test_lqr_fit_and_evaluate(work: Path, results: dict) -> None:
    ok(results['fit-lqr'])
    summary = json.loads((work / 'lqr-run' / 'summary.json').read_text())
    assert len(summary['gain']) == 4
    out = json_of(results['evaluate-lqr'])
    assert finite(out['J_true']) and finite(out['J_hat'])
    assert out['J_hat'] == summary['j_hat']


@pytest.mark.slow
def test_value_json(results: dict) -> None:
    out = json_of(results['value'])
    assert finite(out['relative_rmse'])
    assert len(out['states']) == len(out['v_hat']) == len(out['v_true']) == 3 * 3
    assert all(finite(v) for v in out['v_hat'] + out['v_true'])


@pytest.mark.slow
def test_value_of_a_runs_actor_is_its_closed_form_value(work: Path, results: dict) -> None:
    out = json_of(results['value-actor'])
    assert out['policy'] == 'actor of lqr-run'
    cfg = load_setup(work / 'lqr.yaml')
    params = LQRParams.from_config(cfg.system)
    gain = linear_gain_of(numpy_policy(load_actor(work / 'lqr-run')), params.state_dim)
    assert gain is not None
    states = np.asarray(out['states'])
    p = policy_value_matrix(params, gain, cfg.gamma)
    np.testing.assert_allclose(
        out['v_true'], -np.einsum('ni,ij,nj->n', states, p, states), rtol=1e-9
    )
    assert (
        out['v_true'] != json_of(results['value'])['v_true']
    )  # the run's gain, not the behaviour's


@pytest.mark.slow
def test_gradcheck_json(results: dict) -> None:
    out = json_of(results['gradcheck'])
    assert len(out['policies']) == 3
    for row in out['policies']:
        assert len(row['params']) == len(row['grad_hat']) == len(row['grad_true']) == 2
        assert 0.0 <= row['angle_deg'] <= 180.0
    assert finite(out['median_angle_deg'])


@pytest.mark.slow
def test_bench_quick_json(results: dict) -> None:
    out = json_of(results['bench'])
    assert {'mc', 'unscented', 'sobol-64'} <= set(out['integrals'])
    for name, row in out['integrals'].items():
        for key in ('seconds_per_iteration', 'P_relative_error', 'grad_angle_deg'):
            assert finite(row[key]), (name, key)


@pytest.mark.slow
def test_bag_info_json(results: dict) -> None:
    out = json_of(results['bag-info'])
    assert out['transitions'] == GRID_TRANSITIONS
    assert out['problems'] == []


@pytest.mark.slow
def test_bag_export_round_trips(work: Path, results: dict) -> None:
    from dataclasses import fields

    from poem_ros.bags import read_transitions
    from poem_ros.core.dataset import Transitions
    from poem_ros.envs.generators import generate
    from poem_ros.settings import load_setup
    ok(results['bag-export'])
    exported = Transitions.from_npz(str(work / 'grid.npz'))
    cfg = load_setup(work / 'tiny.yaml')
    for expected in (
        read_transitions([work / 'grid'], cfg),
        generate(cfg, grid=(6, 6, 3), seed=0),
    ):
        assert len(exported) == len(expected) == GRID_TRANSITIONS
        for key in (f.name for f in fields(Transitions)):
            assert np.array_equal(getattr(exported, key), getattr(expected, key)), key


@pytest.mark.slow
def test_config_show_prints_every_key_resolved_and_commented(work: Path, results: dict) -> None:
    text = ok(results['config-show']).stdout
    (work / 'shown.yaml').write_text(text)
    assert load_setup(work / 'shown.yaml') == load_setup(work / 'tiny.yaml')
    assert 'components: [4]  # k, or a list of k' in text and '[≥ 1, ≤ 10000]' in text


def test_config_help_describes_every_key(tmp_path: Path) -> None:
    out = ok(poem_here(tmp_path, 'config', '--help')).stdout
    assert (
        'guard.pessimism: objective mean − pessimism · spread over the ensemble [≥ 0, ≤ 1000]'
        in out
    )
    assert 'system.name: which system' in out
