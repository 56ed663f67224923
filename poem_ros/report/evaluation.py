"""
Ground-truth evaluation of a run's deployable actor (`poem evaluate`).

A run's actor is what gets judged, rebuilt from its weights-only ``actor.state.pt`` as the policy
server rebuilds it (``actor.pt2`` is never opened), by the system's own truth
(:meth:`~poem_ros.envs.base.System.evaluate`): the pendulum's return from hanging down and
gymnasium's mean, the LQR's closed-form J. The model's own Ĵ from summary.json is put beside it.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from poem_ros.core.policies import numpy_policy
from poem_ros.envs.settings import ReadsSystemSections
from poem_ros.envs.systems import make_system
from poem_ros.errors import ConfigError, PoemError, RunNotFoundError
from poem_ros.learn.actor_gate import load_run_actor
from poem_ros.settings import load_setup
import torch

__all__ = ['load_actor', 'numpy_policy', 'evaluate_run', 'check_same_system']


def load_actor(run: Path) -> torch.nn.Module:
    """
    Return the actor of a finished run, rebuilt from its weights-only ``actor.state.pt``.

    A run directory is untrusted input: read whole and checked against its summary.json hashes
    (:func:`~poem_ros.learn.actor_gate.load_run_actor`); its ``actor.pt2`` is never opened, since
    torch.export unpickles parts of it.
    """
    run = Path(run)
    if not (run / 'actor.state.pt').is_file() or not (run / 'summary.json').is_file():
        raise RunNotFoundError(
            f'{run} is not a finished run directory (no actor.state.pt/summary.json)'
        )
    return load_run_actor(run)[0]


def _identity(setup: ReadsSystemSections) -> dict[str, Any]:
    """Return what makes two configs one system: its name, its model and task, its dimensions."""
    system = make_system(setup)
    out: dict[str, Any] = {'name': setup.system.name, 'state_dim': system.state_dim,
                           'action_dim': system.action_dim, 'joints': list(system.joints)}
    if setup.system.name == 'mujoco':
        out.update(model=str(getattr(system, 'params').path), task=setup.system.task)
    return out


def check_same_system(run: Path, setup: ReadsSystemSections) -> None:
    """
    Refuse to judge a run on another system than the one its config.yaml says it learned.

    Another system's score of an actor is meaningless (or a shape error); the other keys (how
    many episodes, how long) may differ.
    """
    own_path = Path(run) / 'config.yaml'
    if not own_path.is_file():
        return
    try:
        own = _identity(load_setup(own_path))
    except PoemError:  # its model file is not where the run was fitted: nothing to compare
        return
    given = _identity(setup)
    differ = [k for k in own if own[k] != given.get(k)]
    if differ:
        raise ConfigError(
            f'{run} learned on {_describe(own)}; this config describes {_describe(given)}'
            f" (its {', '.join(differ)} differ): judge a run on its own system (leave --config"
            ' out to use RUN/config.yaml)'
        )


def _describe(identity: dict[str, Any]) -> str:
    """Return a system's identity in a few words."""
    model = f" {Path(identity['model']).name}" if identity.get('model') else ''
    return (f"{identity['name']}{model} ({identity['state_dim']} state entries,"
            f" {identity['action_dim']} actions)")


def evaluate_run(run: Path, setup: ReadsSystemSections) -> dict[str, Any]:
    """
    Evaluate a finished run's exported actor by the system's truth.

    With the model's own Ĵ beside it; a config of another system than the run's is refused.
    """
    check_same_system(run, setup)
    system = make_system(setup)
    out = system.evaluate(numpy_policy(load_actor(run)))
    summary = json.loads((Path(run) / 'summary.json').read_text())
    out[system.model_score] = summary.get('j_hat')
    if summary.get('j_hat') is not None and 'gamma' in summary:
        out['j_hat_is'] = (
            f"the learned model's estimate of the γ {summary['gamma']:g}-discounted return from"
            " the fit's starts (logged states), not of these episodes"
            + (f"; {summary['j_hat_is']}" if summary.get('j_hat_is') else '')
        )
    return out
