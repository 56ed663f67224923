"""
The Python API for offline scripts.

Load a setup, read bags into transitions, fit, evaluate, load an actor, export.

Everything the ``poem`` command does to bags and runs, as plain functions (no ROS graph is
needed)::

    from poem_ros import api
    setup = api.load_setup('config/pendulum.yaml')
    # Transitions (states, actions, rewards, next_states, ...)
    data = api.read_bags(['bags/bag_0000'], setup)
    api.fit(setup, data, 'runs/s0', seed=0)  # the run directory `poem fit` writes
    api.evaluate('runs/s0', setup)           # ground truth, where the system has it
    policy = api.load_actor('runs/s0')       # numpy (n, state_dim) -> (n, action_dim)

The README's "Python API" section is a complete example, run by the test suite.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, TYPE_CHECKING

from poem_ros.bags import reader, writer
from poem_ros.core.dataset import Transitions
from poem_ros.envs import generators
from poem_ros.learn import run as runs
from poem_ros.report import evaluation
from poem_ros.settings import load_setup, Setup

if TYPE_CHECKING:
    from collections.abc import Sequence

    from poem_ros.envs.base import Policy

__all__ = [
    'Setup',
    'Transitions',
    'load_setup',
    'generate',
    'write_bag',
    'read_bags',
    'bag_info',
    'fit',
    'evaluate',
    'load_actor',
    'export_npz',
]


def generate(setup: Setup, **options: Any) -> Transitions:
    """
    Simulate data of the setup's system, as ``poem generate`` makes it.

    ``grid=(nθ, nω, na)`` or ``episodes``, ``steps``, ``behavior``, ``seed``.
    """
    return generators.generate(setup, **options)


def write_bag(path: str | Path, data: Transitions, setup: Setup) -> Path:
    """
    Write transitions as a rosbag2 bag (mcap) on the setup's topics.

    As the sim would have published them.
    """
    writer.write_bag(path, data, setup)
    return Path(path)


def read_bags(paths: Sequence[str | Path] | str | Path, setup: Setup) -> Transitions:
    """
    Return the transitions of one or more bags.

    Ours, or any ``ros2 bag record`` bag with the setup's topics; what the data lacked or held that
    was dropped is logged as warnings (:func:`bag_info` lists it).
    """
    return reader.read_transitions(paths, setup)


def bag_info(path: str | Path, setup: Setup) -> dict[str, Any]:
    """
    Return what ``poem bag info --json`` prints.

    topics, counts, episodes, transitions and every problem found.
    """
    return reader.bag_info(path, setup)


def fit(setup: Setup, data: Transitions, out: str | Path, seed: int = 0) -> dict[str, Any]:
    """
    Fit the setup's method on the transitions into the run directory ``out``.

    Returns its summary.json.
    """
    return runs.fit_run(setup, data, Path(out), seed=seed)


def evaluate(run: str | Path, setup: Setup) -> dict[str, Any]:
    """
    Ground-truth figures of a run's actor (what ``poem evaluate --json`` prints).

    A robot without a simulator raises :class:`~poem_ros.errors.NoGroundTruthError`.
    """
    return evaluation.evaluate_run(Path(run), setup)


def load_actor(run: str | Path) -> Policy:
    """
    Return a run's actor as a numpy policy (n, state_dim) -> (n, action_dim).

    Rebuilt from its weights only.
    """
    return evaluation.numpy_policy(evaluation.load_actor(Path(run)))


def export_npz(data: Transitions, path: str | Path) -> Path:
    """Return the transitions as an .npz of numpy arrays (what ``poem bag export`` writes)."""
    data.to_npz(str(path))
    return Path(path)
