"""
An honest score: every actor a fit considers, by Ĵ and by the truth (`poem fit --judge`).

Ĵ is the model's opinion of an actor, and the optimiser flatters it. Where a simulator exists
the judge puts each candidate the fit considered (the rollout method's LQR starts, iterates of
the optimiser, the actor it keeps) beside its true return on the system's own judged starts
(:meth:`~poem_ros.envs.base.System.evaluate`), and says how well Ĵ ranks them (Spearman's rank
correlation). The fit itself never sees these numbers: they are a report, not a choice.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass, field
from typing import Any, TYPE_CHECKING

import numpy as np
from poem_ros.core.policies import numpy_policy
from poem_ros.envs.base import System
from poem_ros.envs.behaviours import zero_policy
from poem_ros.errors import NoGroundTruthError, UsageError
from scipy.stats import spearmanr
import torch
from torch import nn

if TYPE_CHECKING:
    from poem_ros.core.poem import EnsembleObjective

__all__ = ['Judge', 'judge_iterations']


def judge_iterations(iterations: int, count: int = 8) -> set[int]:
    """Return the iterations the judge keeps: ``count`` + 1 spread evenly, first and last."""
    return {int(round(i)) for i in np.linspace(0, iterations, count + 1)}


@dataclass
class Judge:
    """
    Candidates (label, weights) kept while fitting, scored by Ĵ and the truth at the end.

    The truth is the system's own, on the episodes its sections judge by.
    """

    system: System
    candidates: list[tuple[str, dict[str, torch.Tensor]]] = field(default_factory=list)

    def __post_init__(self) -> None:
        """Score the zero command (the reference beside every candidate), or refuse at once."""
        try:
            self.score_name = self.system.score()
            self.zero = float(self.system.evaluate(zero_policy(self.system))[
                self.score_name])
        except NoGroundTruthError as exc:
            raise UsageError(
                f'--judge needs a simulator of the system to score actors on: {exc}'
            ) from None

    def keep(self, label: str, actor: nn.Module) -> None:
        """Keep a copy of the actor's weights as the candidate ``label``."""
        self.candidates.append((label, copy.deepcopy(actor.state_dict())))

    def truth(self, actor: nn.Module) -> float:
        """Return the actor's true return on the system's judged starts."""
        return float(self.system.evaluate(numpy_policy(actor))[self.score_name])

    def report(self, actor: nn.Module, objective: EnsembleObjective,
               log: Any) -> dict[str, Any]:
        """
        Score every candidate by Ĵ and the truth; log a line each and the rank correlation.

        ``actor`` is a module of the candidates' shape (its weights are restored afterwards).
        """
        kept = copy.deepcopy(actor.state_dict())
        rows = []
        for label, weights in self.candidates:
            actor.load_state_dict(weights)
            j_hat = float(objective.evaluate(actor)[0])
            rows.append({'candidate': label, 'j_hat': j_hat, 'true_return': self.truth(actor)})
            log(f'judge: {label}: Ĵ {j_hat:.5g}, true {self.score_name}'
                f" {rows[-1]['true_return']:.5g}")
        actor.load_state_dict(kept)
        js = np.array([r['j_hat'] for r in rows])
        truths = np.array([r['true_return'] for r in rows])
        rho = (float(spearmanr(js, truths).statistic)
               if len(rows) > 2 and np.ptp(js) > 0 and np.ptp(truths) > 0 else float('nan'))
        log(f'judge: Spearman rank correlation of Ĵ with the true {self.score_name} over'
            f' {len(rows)} candidates: {rho:.3g} (the zero command: true {self.score_name}'
            f' {self.zero:.5g})')
        return {'score': self.score_name, 'candidates': rows, 'spearman': rho,
                'zero_command': self.zero}
