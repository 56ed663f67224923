"""
The actor a policy server runs, on the backend it is configured for (ROS-free).

``torch``: the actor rebuilt from the run's weights-only ``actor.state.pt`` (the load gate of
:mod:`~poem_ros.learn.actor_gate`). ``onnxruntime``: the run's ``actor.onnx``, read from the same
hash-checked bytes as every other file of the run, served only when its contract names that very
``actor.state.pt`` and config, when it answers as the rebuilt weights do on the gate's states (to
:data:`~poem_ros.learn.onnx_actor.PARITY_TOL`; float32 actors to their own tolerance) and when it
passes the same gate itself. Either way the run's data support (:mod:`~poem_ros.learn.support`)
comes with it, so the server can tell when the robot has left the states the run was fitted on.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from poem_ros.envs.base import System
from poem_ros.errors import ActorError, PoemError
from poem_ros.learn.actor_gate import check_actor, load_checked_actor
from poem_ros.learn.onnx_actor import ONNX_FILE, OnnxActor, parity_tolerance
from poem_ros.learn.run_seal import gate_states_of, SealedRun
from poem_ros.learn.support import Support, support_of_run
import torch

__all__ = ['BACKENDS', 'ServedActor', 'torch_answer', 'onnx_answer', 'load_served_actor']

BACKENDS = ('torch', 'onnxruntime')
"""What runs the actor: torch on the rebuilt weights, or onnxruntime on actor.onnx."""


@dataclass(frozen=True)
class ServedActor:
    """An actor that passed the gate: a function of (n, ds) float64 states, its run, support."""

    answer: Callable[[np.ndarray], np.ndarray]
    sealed: SealedRun
    backend: str
    support: Support | None


def torch_answer(module: torch.nn.Module) -> Callable[[np.ndarray], np.ndarray]:
    """Return the numpy function of a torch actor (no gradients, float64 in and out)."""
    def answer(states: np.ndarray) -> np.ndarray:
        with torch.no_grad():
            return module(torch.from_numpy(np.ascontiguousarray(states, np.float64))).numpy()
    return answer


def onnx_answer(sealed: SealedRun, module: torch.nn.Module, system: System, probes: np.ndarray,
                logged: tuple[np.ndarray, np.ndarray] | None) -> OnnxActor:
    """
    Return the run's actor.onnx as a session, if it is the run's own and answers as its weights do.

    ActorError where the run has none, its contract names other weights or another config, its
    sizes do not fit the system, or it differs from the rebuilt weights by more than
    :data:`PARITY_TOL` on the gate's states: the box ``probes`` and the run's ``logged`` (s, s′).
    """
    where = sealed.run / ONNX_FILE
    data = sealed.data.get(ONNX_FILE)
    if data is None:
        raise ActorError(
            f'run {sealed.run} has no {ONNX_FILE} listed in its summary.json (written by'
            ' `poem fit` since the ONNX export; refit it, or serve it with'
            ' policy_server.backend torch)'
        )
    try:
        onnx = OnnxActor(data, where)
    except PoemError as exc:
        raise ActorError(str(exc)) from None
    contract, files = onnx.contract, sealed.summary['files']
    for name in ('actor.state.pt', 'config.yaml'):
        if name in files and contract.files.get(name) != files[name]:
            raise ActorError(
                f'{where} was exported from another {name} than the run holds (its contract lists'
                f' sha256 {str(contract.files.get(name))[:16]}…, the run {files[name][:16]}…):'
                ' refused'
            )
    if (onnx.state_dim, onnx.action_dim) != (system.state_dim, system.action_dim):
        raise ActorError(
            f'{where} maps {onnx.state_dim} state entries to {onnx.action_dim} actions; the'
            f' system has {system.state_dim} and {system.action_dim}: refused'
        )
    states = probes if logged is None else np.vstack([probes, *logged])
    want = torch_answer(module)(states)
    diff, tol = float(np.max(np.abs(onnx(states) - want))), parity_tolerance(module, want)
    if not diff <= tol:
        raise ActorError(
            f"{where} answers up to {diff:.3g} away from the run's weights on"
            f' {len(states)} gate states (more than {tol:.3g}): refused'
        )
    return onnx


def load_served_actor(path: str | Path, system: System, probes: np.ndarray, backend: str,
                      max_saturated: float = 1.0, root: Path | None = None,
                      key: bytes | None = None, max_chatter: float = 1.0) -> ServedActor:
    """
    Load a run whole, gate it and return its actor on ``backend``; ActorError says why not.

    The weights are always rebuilt and gated
    (:func:`~poem_ros.learn.actor_gate.load_checked_actor`): they are what an ONNX file is checked
    against.
    """
    if backend not in BACKENDS:
        raise ActorError(f'policy_server.backend must be one of {list(BACKENDS)}, got {backend!r}')
    module, sealed = load_checked_actor(path, system, probes, max_saturated, root, key,
                                        max_chatter)
    answer: Callable[[np.ndarray], np.ndarray] = torch_answer(module)
    if backend == 'onnxruntime':
        logged = gate_states_of(sealed, system.state_dim)  # checked by the gate above already
        onnx = onnx_answer(sealed, module, system, probes, logged)
        check_actor(onnx, sealed.run / ONNX_FILE, system, probes, max_saturated, logged,
                    max_chatter)
        answer = onnx
    try:
        support = support_of_run(sealed, system.state_dim, tuple(system.angles))
    except PoemError as exc:
        raise ActorError(str(exc)) from None
    return ServedActor(answer, sealed, backend, support)
