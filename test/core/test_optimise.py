"""
The optimisation loop.

Ascent on Ĵ, resumable checkpoints, the Ĵ-range guard and holdout selection.
"""

from __future__ import annotations

import copy
import math
from pathlib import Path

import numpy as np
from poem_ros.core.optimise import optimise, OptimiserSettings
from poem_ros.core.poem import EnsembleObjective
from poem_ros.errors import SingularSystemError
import pytest
from tiny_lqr import tiny_lqr
import torch


@pytest.fixture(scope='module')
def problem(_one_thread):
    """
    Return a deterministic (unscented) Ĵ of a small LQR model and an actor factory.

    The factory gives identical fresh actors.
    """
    obj, fresh = tiny_lqr({'mixture': {'components': [4]},
                           'transition': {'integral': 'unscented', 'samples': 64, 'support': 40}},
                          episodes=20, support=40)
    return EnsembleObjective([obj]), fresh


def _same_rows(a: list[dict], b: list[dict]) -> bool:
    """Row-wise equality that treats NaN (a rejected step's gradient norm) as equal to NaN."""
    def norm(row):
        return {k: 'nan' if isinstance(v, float) and math.isnan(v) else v for k, v in row.items()}
    return len(a) == len(b) and all(norm(x) == norm(y) for x, y in zip(a, b))


def _rows_without_time(history):
    return [{k: v for k, v in row.items() if k != 'seconds'} for row in history]


def test_j_hat_increases(problem) -> None:
    objective, fresh = problem
    actor = fresh()
    j0 = objective.evaluate(actor)[0]
    seen = []
    result = optimise(
        actor, objective, OptimiserSettings(lr=0.01, iterations=30), on_iteration=seen.append
    )
    js = [row['j_hat'] for row in result.history]
    assert [row['iteration'] for row in result.history] == list(range(30))
    assert seen == result.history
    assert js[0] == pytest.approx(j0, rel=1e-12)
    assert all(b > a for a, b in zip(js, js[1:]))  # small steps on a smooth, deterministic Ĵ
    j_end = objective.evaluate(actor)[0]
    assert j_end == pytest.approx(js[-1], rel=1e-12) and js[-1] > j0 + 0.1 * abs(j0)
    assert all(math.isfinite(row['grad_norm']) and row['grad_norm'] > 0 for row in result.history)
    assert result.rejected_steps == 0 and result.final_j_hat == js[-1]
    # without a holdout the actor is left at, and returns, the last iterate whose Ĵ was checked
    for key, value in actor.state_dict().items():
        assert torch.equal(result.best_state[key], value)


def test_resume_continues_from_the_checkpoint(problem, tmp_path: Path) -> None:
    objective, fresh = problem
    ckpt = tmp_path / 'checkpoint.pt'
    settings = OptimiserSettings(lr=0.01, iterations=10, checkpoint_every=5)
    first = optimise(fresh(), objective, settings, checkpoint=ckpt)
    assert ckpt.is_file() and len(first.history) == 10
    assert sorted(p.name for p in tmp_path.iterdir()) == ['checkpoint.pt']
    resumed_actor = fresh()
    resumed = optimise(
        resumed_actor,
        objective,
        OptimiserSettings(lr=0.01, iterations=20, checkpoint_every=5),
        checkpoint=ckpt,
    )
    assert len(resumed.history) == 20
    assert [row['iteration'] for row in resumed.history] == list(range(20))
    assert resumed.history[:10] == first.history
    # identical to one uninterrupted run: the Adam moments came back with the actor
    straight_actor = fresh()
    straight = optimise(straight_actor, objective, OptimiserSettings(lr=0.01, iterations=20))
    for a, b in zip(
        _rows_without_time(resumed.history[10:]), _rows_without_time(straight.history[10:])
    ):
        assert a['iteration'] == b['iteration']
        assert a['j_hat'] == pytest.approx(b['j_hat'], rel=1e-12)
    torch.testing.assert_close(resumed_actor.gain, straight_actor.gain, rtol=1e-12, atol=0)


def _bounded_run(problem, iterations: int):
    objective, fresh = problem
    actor = fresh()
    start = copy.deepcopy(actor.state_dict())
    j0 = objective.evaluate(actor)[0]
    settings = OptimiserSettings(lr=0.01, iterations=iterations, j_bounds=(j0 - 1e-12, j0 + 1e-12))
    result = optimise(actor, objective, settings)
    return actor, start, j0, result


def test_steps_that_leave_the_j_bounds_are_rejected(problem) -> None:
    actor, start, j0, result = _bounded_run(problem, iterations=10)
    assert result.rejected_steps > 0
    rejected = [row for row in result.history if row.get('rejected')]
    assert len(rejected) == result.rejected_steps
    assert all(not (j0 - 1e-12 <= row['j_hat'] <= j0 + 1e-12) for row in rejected)
    # each rejection halves the learning rate
    assert result.history[-1]['lr'] == pytest.approx(0.01 * 0.5 ** result.rejected_steps)
    for key, value in start.items():
        assert torch.equal(actor.state_dict()[key], value), key
    assert result.final_j_hat == pytest.approx(j0, abs=1e-12)


def test_the_returned_state_is_the_last_accepted_iterate(problem) -> None:
    # an odd count makes the last iteration an accepted one (accept, reject, accept, …)
    actor, start, j0, result = _bounded_run(problem, iterations=11)
    assert result.rejected_steps > 0
    objective, _ = problem
    for key, value in start.items():
        assert torch.equal(result.best_state[key], value), key
    assert objective.evaluate(actor)[0] == pytest.approx(result.final_j_hat, abs=1e-12)


class _ScriptedHoldout:
    """A holdout whose scores follow a script; it remembers the actor state at each call."""

    def __init__(self, scores: list[float]) -> None:
        self.scores = list(scores)
        self.states: list[dict[str, torch.Tensor]] = []

    def evaluate(self, actor):
        self.states.append(copy.deepcopy(actor.state_dict()))
        score = self.scores[len(self.states) - 1]
        if score is None:
            raise SingularSystemError('scripted')
        return score, [score]


def test_holdout_selects_the_best_scored_checkpoint(problem) -> None:
    objective, fresh = problem
    holdout = _ScriptedHoldout([1.0, 5.0, None, 3.0])  # scored at iterations 0, 5, 10, 15
    actor = fresh()
    result = optimise(
        actor, objective, OptimiserSettings(lr=0.01, iterations=15, eval_every=5), holdout=holdout
    )
    assert len(holdout.states) == 4
    assert result.best_iteration == 5 and result.best_score == 5.0
    for key, value in holdout.states[1].items():
        assert torch.equal(result.best_state[key], value), key
    assert not torch.equal(
        result.best_state['gain'], actor.state_dict()['gain']
    )  # not the last iterate
    scored = {row['iteration']: row['j_holdout'] for row in result.history if 'j_holdout' in row}
    assert scored == {0: 1.0, 5: 5.0, 10: float('-inf')}


def test_holdout_final_iterate_can_win(problem) -> None:
    objective, fresh = problem
    holdout = _ScriptedHoldout([1.0, 2.0, 9.0])  # iterations 0, 4, 8 (the end)
    actor = fresh()
    result = optimise(
        actor, objective, OptimiserSettings(lr=0.01, iterations=8, eval_every=4), holdout=holdout
    )
    assert result.best_iteration == 8 and result.best_score == 9.0
    for key, value in actor.state_dict().items():
        assert torch.equal(result.best_state[key], value)


def test_holdout_with_a_real_objective_picks_its_maximum(problem) -> None:
    objective, fresh = problem
    actor = fresh()
    states, scores = [], []

    class Recording(EnsembleObjective):
        def evaluate(self, a):
            out = super().evaluate(a)
            states.append(copy.deepcopy(a.state_dict()))
            scores.append(out[0])
            return out

    holdout = Recording(objective.members)
    result = optimise(
        actor, objective, OptimiserSettings(lr=0.05, iterations=12, eval_every=3), holdout=holdout
    )
    best = int(np.argmax(scores))
    assert result.best_score == scores[best] and result.best_iteration == 3 * best
    assert torch.equal(result.best_state['gain'], states[best]['gain'])


def test_should_stop_ends_the_loop(problem) -> None:
    objective, fresh = problem
    calls = []

    def stop() -> bool:
        calls.append(1)
        return len(calls) > 4

    result = optimise(
        fresh(), objective, OptimiserSettings(lr=0.01, iterations=50), should_stop=stop
    )
    assert len(result.history) == 4


def test_resume_keeps_the_rejected_step_count(problem, tmp_path: Path) -> None:
    objective, fresh = problem
    actor = fresh()
    j0 = objective.evaluate(actor)[0]
    bounds = (j0 - 1e-12, j0 + 1e-12)
    ckpt = tmp_path / 'checkpoint.pt'
    first = optimise(
        actor,
        objective,
        OptimiserSettings(lr=0.01, iterations=10, checkpoint_every=5, j_bounds=bounds),
        checkpoint=ckpt,
    )
    assert first.rejected_steps == sum(bool(row.get('rejected')) for row in first.history) > 0
    resumed = optimise(
        fresh(),
        objective,
        OptimiserSettings(lr=0.01, iterations=20, checkpoint_every=5, j_bounds=bounds),
        checkpoint=ckpt,
    )
    assert _same_rows(resumed.history[:10], first.history)
    assert resumed.rejected_steps == sum(bool(row.get('rejected')) for row in resumed.history)


def test_a_resumed_bounded_run_ends_where_an_uninterrupted_one_does(
    problem, tmp_path: Path
) -> None:
    objective, fresh = problem
    actor = fresh()
    start = copy.deepcopy(actor.state_dict())
    j0 = objective.evaluate(actor)[0]
    bounds = (j0 - 1e-12, j0 + 1e-12)
    ckpt = tmp_path / 'checkpoint.pt'
    optimise(
        actor,
        objective,
        OptimiserSettings(lr=0.01, iterations=5, checkpoint_every=5, j_bounds=bounds),
        checkpoint=ckpt,
    )
    resumed_actor = fresh()
    optimise(
        resumed_actor,
        objective,
        OptimiserSettings(lr=0.01, iterations=10, checkpoint_every=5, j_bounds=bounds),
        checkpoint=ckpt,
    )
    straight_actor = fresh()
    optimise(straight_actor, objective, OptimiserSettings(lr=0.01, iterations=10, j_bounds=bounds))
    assert torch.equal(
        straight_actor.gain, start['gain']
    )  # the uninterrupted run is back at its start
    assert torch.equal(resumed_actor.gain, straight_actor.gain)


def test_without_holdout_best_iteration_is_the_iteration_count(problem) -> None:
    objective, fresh = problem
    result = optimise(fresh(), objective, OptimiserSettings(lr=0.01, iterations=7))
    assert result.best_iteration == 7


def test_resumed_run_without_holdout_reports_its_true_iteration(problem, tmp_path: Path) -> None:
    objective, fresh = problem
    ckpt = tmp_path / 'checkpoint.pt'
    optimise(
        fresh(),
        objective,
        OptimiserSettings(lr=0.01, iterations=10, checkpoint_every=5),
        checkpoint=ckpt,
    )
    resumed = optimise(
        fresh(),
        objective,
        OptimiserSettings(lr=0.01, iterations=20, checkpoint_every=5),
        checkpoint=ckpt,
    )
    assert len(resumed.history) == 20
    assert resumed.best_iteration == 20
