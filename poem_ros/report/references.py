"""
What a learned arm controller is measured against on the true physics, on the judged starts.

Zero torque, the task's expert (its LQR with the task's own Q and R) and the best of the LQRs with
R × {1, 10, 100}, each linearised by MuJoCo at system.reward_target at rest and judged on exactly
the episodes :meth:`~poem_ros.envs.base.System.evaluate` judges an actor on (``poem evaluate
--references``, ``poem bench arms``).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, TYPE_CHECKING

import numpy as np
from poem_ros.envs.base import System
from poem_ros.envs.behaviours import zero_policy
from poem_ros.envs.mujoco_expert import task_lqr
from poem_ros.envs.mujoco_system import MujocoSystem
from poem_ros.envs.systems import make_system
from poem_ros.errors import UsageError

if TYPE_CHECKING:
    from poem_ros.envs.settings import ReadsSystemSections

__all__ = ['R_SCALES', 'references', 'with_references']

R_SCALES = (1.0, 10.0, 100.0)
"""The LQR reference is the best of these multiples of the task's action cost R."""


def _score(system: System, policy: Callable[[np.ndarray], np.ndarray]) -> float:
    """Return the mean return of the judged episodes under a numpy policy."""
    return float(system.evaluate(policy)[system.score()])


def references(setup: ReadsSystemSections, system: System | None = None) -> dict[str, float]:
    """
    Return zero torque's, the expert's and the best LQR's returns (and that LQR's R scale).

    Only a MuJoCo system with ``system.task: quadratic`` has an LQR to linearise; any other is
    refused in one line. ``system``: ``setup``'s, where the caller has built it already.
    """
    system = make_system(setup) if system is None else system
    if not isinstance(system, MujocoSystem) or system.params.quadratic is None:
        raise UsageError(
            f'references need a MuJoCo model with system.task quadratic (an LQR about'
            f' system.reward_target); this config is system.name {setup.system.name}'
            f' task {setup.system.task}'
        )
    lqr = {s: _score(system, task_lqr(system, s)) for s in R_SCALES}
    best = max(lqr, key=lqr.__getitem__)
    return {
        'zero': _score(system, zero_policy(system)),
        'expert': lqr[1.0],
        'lqr': lqr[best],
        'lqr_r_scale': best,
    }


def with_references(figures: dict[str, Any], setup: ReadsSystemSections) -> dict[str, Any]:
    """
    Return ``figures`` with ``references`` and the actor's ``cost_ratio_lqr`` added.

    The ratio is the actor's return over the LQR's: both are negative costs, so 1.0 is the LQR's
    cost and 2.0 twice it.
    """
    system = make_system(setup)
    refs = references(setup, system)
    actor = float(figures[system.score()])
    return {**figures, 'references': refs, 'cost_ratio_lqr': actor / refs['lqr']}
