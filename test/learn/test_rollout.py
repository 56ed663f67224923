"""
The rollout method end to end on a shipped arm.

config/robot.yaml's learning sections, a run directory, and the actor judged by MuJoCo rollouts
against the LQR on the true physics.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
from poem_ros.core.dataset import Transitions
from poem_ros.envs.generators import generate, gym_log
from poem_ros.envs.systems import make_system
from poem_ros.learn.rollout import subsample_episodes
from poem_ros.learn.run import fit_run
from poem_ros.report.arms import arm_setup
from poem_ros.report.evaluation import evaluate_run
from poem_ros.report.references import references
from poem_ros.settings import load_setup, packaged_config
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
    score = evaluate_run(run, setup)[system.score()]
    refs = references(setup)
    assert refs['zero'] < 50 * refs['lqr']  # zero torque folds the arm down
    assert score >= 1.15 * refs['lqr'], (score, refs)


def test_every_choice_is_logged_and_kept(arm3) -> None:
    _, run, summary, lines = arm3
    text = '\n'.join(lines)
    for part in ('rollout: k_g', 'rollout: kinematics on', 'R² 1.0000', 'rollout: T 100',
                 'trust region below', 'rollout: held-out error', '10-step',
                 'starts from an LQR'):
        assert part in text, part
    kept = json.loads((Path(run) / 'summary.json').read_text())['rollout']
    assert kept['initialisation']['start'] == 'lqr'
    assert len(kept['initialisation']['candidates_j_hat']) == 2
    held = kept['ensemble']['heldout']
    assert kept['ensemble']['members'] == 1 and held['H'] == 10
    assert 0 < held['one_model']['one_step'] < held['one_model']['h_step']
    assert summary['components'] in (1, 3) and (Path(run) / 'rollout.npz').is_file()


def test_the_same_seed_gives_the_same_actor(arm3, tmp_path: Path) -> None:
    setup, run, summary, _ = arm3
    again = fit_run(setup, generate(setup, seed=0), tmp_path / 'again', 0)
    assert again['j_hat'] == pytest.approx(summary['j_hat'], rel=1e-12)  # threaded BLAS sums
    assert again['gain'] == pytest.approx(summary['gain'], rel=1e-9, abs=1e-12)


def test_a_big_log_is_subsampled_by_whole_seeded_episodes() -> None:
    lengths = np.array([30, 5, 50, 20, 40, 10])
    episodes = np.repeat(np.arange(6), lengths)
    n = len(episodes)
    data = Transitions(np.arange(n)[:, None], np.zeros((n, 1)), np.zeros(n),
                       np.arange(n)[:, None] + 1, np.zeros(n, bool), np.zeros(n, bool), episodes)
    kept, why = subsample_episodes(data, 60, seed=0)
    ids = np.unique(kept.episodes)
    assert len(kept) <= 60 and len(kept) == lengths[ids].sum()  # whole episodes only
    assert np.all(np.diff(kept.states[:, 0]) > 0) and f'of {n} logged' in why  # logged order
    again, _ = subsample_episodes(data, 60, seed=0)
    np.testing.assert_array_equal(again.states, kept.states)
    assert subsample_episodes(data, 0, seed=0)[0] is data
    assert len(subsample_episodes(data, 1, seed=0)[0]) >= 1  # one episode however small the cap
    others = [subsample_episodes(data, 60, seed=s)[0].episodes for s in range(1, 6)]
    assert any(not np.array_equal(o, kept.episodes) for o in others)  # the seed chooses


def test_hopper_from_a_random_log_is_judged_as_d4rl_judges_it(tmp_path: Path) -> None:
    setup = load_setup(packaged_config('hopper.yaml')).override({
        'evaluate': {'gym_episodes': 3, 'gym_steps': 200},
        'rollout': {'components': [1, 3], 'max_transitions': 1500, 'horizon': 20},
        'optimizer': {'iterations': 3},
        'policy': {'hidden': [8]},
    })
    system = make_system(setup)
    rng = np.random.default_rng(0)
    data = gym_log(system, lambda s: rng.uniform(-1, 1, (len(s), 3)), 3000, 1000,
                   np.random.default_rng(1))
    run = tmp_path / 'hopper'
    fit_run(setup, data, run, seed=0)
    chosen = json.loads((run / 'summary.json').read_text())['rollout']
    used = chosen['transitions']
    assert 'of 3000 logged transitions' in used and int(used.split()[0]) <= 1500
    result = evaluate_run(run, setup)
    assert result['d4rl_score'] == pytest.approx(
        100 * (result['gym_mean_200'] + 20.272305) / (3234.3 + 20.272305))
    assert 0 < result['random_return_here'] < 200  # a random hopper falls within tens of steps


def test_an_auto_ensemble_keeps_the_kind_of_lower_held_out_error_and_says_both(
        tmp_path: Path) -> None:
    setup = arm_setup('reacher', 'random').override({
        'data': {'episodes': 12},
        'evaluate': {'gym_episodes': 3},
        'rollout': {'components': [1], 'lqr_starts': 1, 'ensemble': 2, 'ensemble_model': 'auto',
                    'mlp_hidden': [16, 16], 'mlp_epochs': 5},
        'optimizer': {'iterations': 2},
    })
    lines: list[str] = []
    fit_run(setup, generate(setup, seed=0), tmp_path / 'run', 0, lines.append)
    kept = json.loads((tmp_path / 'run' / 'summary.json').read_text())['rollout']['ensemble']
    held = kept['heldout']
    errors = {kind: held[f'ensemble_mean_{kind}']['h_step'] for kind in ('mixture', 'mlp')}
    assert kept['members'] == 2 and kept['model'] == min(errors, key=errors.__getitem__)
    assert held['ensemble_mean'] == held[f"ensemble_mean_{kept['model']}"]
    text = '\n'.join(lines)
    assert 'of 2 mixture member(s)' in text and 'of 2 mlp member(s)' in text and '— kept' in text
    assert ('probabilistic MLPs' in text) == (kept['model'] == 'mlp')
    assert 'training 2 probabilistic MLP member(s)' in text
    assert 'MLP member 2/2 trained: 5 epoch(s), best held-out mse' in text


def test_a_value_beyond_the_horizon_is_warmed_up_said_and_kept(tmp_path: Path) -> None:
    setup = arm_setup('reacher', 'random').override({
        'data': {'episodes': 12},
        'evaluate': {'gym_episodes': 3},
        'rollout': {'components': [1], 'lqr_starts': 1, 'horizon': 10, 'critic': 'td',
                    'critic_hidden': [16], 'critic_warmup': 50, 'critic_steps': 2},
        'optimizer': {'iterations': 3},
    })
    lines: list[str] = []
    fit_run(setup, generate(setup, seed=0), tmp_path / 'run', 0, lines.append)
    summary = json.loads((tmp_path / 'run' / 'summary.json').read_text())['rollout']
    critic = summary['critic']
    assert critic['kind'] == 'td' and critic['warmup_steps'] == 50
    assert np.isfinite(critic['warmup_loss']) and critic['warmup_loss'] >= 0
    # V starts at 0 and the warm-up moves it: Ĵ before it is the LQR start's, after it is not
    assert critic['j_hat_before_warmup'] == max(summary['initialisation']['candidates_j_hat'])
    assert summary['start_j_hat'] != critic['j_hat_before_warmup']
    assert any('value beyond T by TD(λ 0.95)' in line for line in lines)
    kept = json.loads((tmp_path / 'run' / 'summary.json').read_text())
    assert "V's opinion" in kept['j_hat_is']
