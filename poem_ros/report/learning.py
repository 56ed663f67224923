"""
The true return of the policy along a `poem fit`-style optimisation.

With Ĵ at every iteration.
"""

from __future__ import annotations

from typing import Any, TYPE_CHECKING

from poem_ros.core.dataset import Transitions
from poem_ros.core.optimise import optimise
from poem_ros.learn.estimators import build_objective
from poem_ros.report.evaluation import numpy_policy

if TYPE_CHECKING:
    from poem_ros.learn.sections import ReadsProblemSections

__all__ = ['learning_curve']


def learning_curve(setup: ReadsProblemSections, data: Transitions, seed: int,
                   every: int) -> dict[str, Any]:
    """
    Optimise as `poem fit` does and record the true score every ``every`` iterations.

    Ĵ at each.
    """
    problem = build_objective(setup, data, seed)
    system = problem.system
    score = system.score()
    truth: list[tuple[int, float]] = []

    def record(row: dict[str, Any]) -> None:
        """Judge the actor by the truth on every ``every``-th iteration."""
        if row['iteration'] % every == 0:
            truth.append((
                row['iteration'],
                float(system.evaluate(numpy_policy(problem.actor))[score]),
            ))

    result = optimise(
        problem.actor, problem.objective, problem.settings, problem.holdout, None, record
    )
    problem.actor.load_state_dict(result.best_state)
    final = float(system.evaluate(numpy_policy(problem.actor))[score])
    truth.append((len(result.history), final))
    return {'iterations': [i for i, _ in truth], 'true': [v for _, v in truth],
            'j_hat': [h['j_hat'] for h in result.history], 'final_true': final, 'score': score}
