"""
The actor a policy server runs, on the backend it is configured for (ROS-free).

``torch``: the actor rebuilt from the run's weights-only ``actor.state.pt`` (the load gate of
:mod:`~poem_ros.learn.actor_gate`). ``onnxruntime``: the run's ``actor.onnx``, read from the same
hash-checked bytes as every other file of the run, served only when its graph is one the exporter
makes (:mod:`~poem_ros.learn.onnx_graph`), its contract names that very ``actor.state.pt`` and
config and says what that config.yaml says, when it answers as the rebuilt weights do on the gate's
states (to :data:`~poem_ros.learn.onnx_actor.PARITY_TOL`; float32 actors to their own tolerance)
both in one batch and one state at a time, as the server asks, and when it passes the same gate
itself. Either way the run's data support (:mod:`~poem_ros.learn.support`)
comes with it, so the server can tell when the robot has left the states the run was fitted on.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
import time

import numpy as np
from poem_ros.envs.base import System
from poem_ros.errors import ActorError, PoemError
from poem_ros.learn.actor_gate import check_actor, load_checked_actor
from poem_ros.learn.contract import Contract, contract_of
from poem_ros.learn.onnx_actor import ONNX_FILE, OnnxActor, parity_tolerance
from poem_ros.learn.run_seal import gate_states_of, SealedRun
from poem_ros.learn.support import Support, support_of_run
from poem_ros.settings import setup_from_text
import torch

__all__ = ['BACKENDS', 'CONFIG_FIELDS', 'ServedActor', 'torch_answer', 'onnx_answer',
           'check_config', 'load_served_actor']

BACKENDS = ('torch', 'onnxruntime')
"""What runs the actor: torch on the rebuilt weights, or onnxruntime on actor.onnx."""
CONFIG_FIELDS = ('joints', 'state_fields', 'state_layout', 'angles', 'actions', 'action_low',
                 'action_high', 'dt')
"""The contract's fields that must equal what the run's config.yaml makes of them."""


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
                logged: tuple[np.ndarray, np.ndarray] | None,
                period: float | None = None) -> OnnxActor:
    """
    Return the run's actor.onnx as a session, if it is the run's own and answers as its weights do.

    ActorError where the run has none, its graph is not one the exporter makes, its contract
    names other weights or another config or says other than the run's config.yaml
    (:func:`check_config`), its sizes do not fit the system, it differs from the rebuilt weights
    by more than :data:`PARITY_TOL` on the gate's states (the box ``probes`` and the run's
    ``logged`` (s, s′)) in one batch or asked one state at a time as the server asks, or (with a
    control ``period`` in seconds) one state at a time takes longer than the period.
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
    check_config(sealed, onnx.contract)
    states = probes if logged is None else np.vstack([probes, *logged])
    want = torch_answer(module)(states)
    tol = parity_tolerance(module, want)
    _parity(onnx(states), want, tol, where, f'{len(states)} gate states in one batch')
    one, seconds = _one_at_a_time(onnx, states, where)
    _parity(one, want, tol, where, f'{len(states)} gate states one at a time (batch 1, as served)')
    typical = float(np.median(seconds))
    if period is not None and typical > period:
        raise ActorError(f'{where} takes {typical * 1e3:.3g} ms per state at batch 1 (median),'
                         f' more than the control period {period:g} s: refused')
    return onnx


def _one_at_a_time(onnx: OnnxActor, states: np.ndarray,
                   where: Path) -> tuple[np.ndarray, np.ndarray]:
    """Return the answers to ``states`` asked one row at a time, as the server asks, and times."""
    rows, seconds = [], np.empty(len(states))
    for i, x in enumerate(states):
        t0 = time.perf_counter()
        try:
            out = np.asarray(onnx(x.reshape(1, -1)), dtype=np.float64)
        except Exception as exc:  # noqa: BLE001 - a graph failing at batch 1 is unusable
            raise ActorError(f'{where} fails on one state at a time (batch 1):'
                             f' {type(exc).__name__}: {" ".join(str(exc).split())[:160]}'
                             ': refused') from None
        seconds[i] = time.perf_counter() - t0
        if out.shape != (1, onnx.action_dim):
            raise ActorError(f'{where} answers one state with shape {out.shape}: refused')
        rows.append(out[0])
    return np.vstack(rows), seconds


def _parity(got: np.ndarray, want: np.ndarray, tol: float, where: Path, how: str) -> None:
    """Refuse an ONNX answer that is not the weights' (NaN included) on the gate's states."""
    diff = float(np.max(np.abs(got - want))) if got.shape == want.shape else np.inf
    if not diff <= tol:
        raise ActorError(f"{where} answers up to {diff:.3g} away from the run's weights on"
                         f' {how} (more than {tol:.3g}): refused')


def check_config(sealed: SealedRun, contract: Contract) -> None:
    """
    Refuse a contract whose dt, joints, action box or state layout are not the run's config.yaml.

    A C++ consumer reads exactly those fields; the Python server reads the config. Both must say
    the same, or the run is refused (ActorError naming the fields).
    """
    raw = sealed.data.get('config.yaml')
    if raw is None:
        return
    try:
        expected = contract_of(setup_from_text(raw, str(sealed.run / 'config.yaml')),
                               contract.files)
    except PoemError as exc:
        raise ActorError(str(exc)[:300]) from None
    wrong = [f for f in CONFIG_FIELDS if getattr(contract, f) != getattr(expected, f)]
    if wrong:
        raise ActorError(f"{sealed.run / ONNX_FILE}'s contract differs from the run's config.yaml"
                         f' in {wrong}: refused')


def load_served_actor(path: str | Path, system: System, probes: np.ndarray, backend: str,
                      max_saturated: float = 1.0, root: Path | None = None,
                      key: bytes | None = None, max_chatter: float = 1.0,
                      period: float | None = None) -> ServedActor:
    """
    Load a run whole, gate it and return its actor on ``backend``; ActorError says why not.

    The weights are always rebuilt and gated
    (:func:`~poem_ros.learn.actor_gate.load_checked_actor`): they are what an ONNX file is checked
    against (:func:`onnx_answer`; ``period``: the control period it must answer one state within).
    """
    if backend not in BACKENDS:
        raise ActorError(f'policy_server.backend must be one of {list(BACKENDS)}, got {backend!r}')
    module, sealed = load_checked_actor(path, system, probes, max_saturated, root, key,
                                        max_chatter)
    answer: Callable[[np.ndarray], np.ndarray] = torch_answer(module)
    if backend == 'onnxruntime':
        logged = gate_states_of(sealed, system.state_dim)  # checked by the gate above already
        onnx = onnx_answer(sealed, module, system, probes, logged, period)
        check_actor(onnx, sealed.run / ONNX_FILE, system, probes, max_saturated, logged,
                    max_chatter)
        answer = onnx
    try:
        support = support_of_run(sealed, system.state_dim, tuple(system.angles))
    except PoemError as exc:
        raise ActorError(str(exc)) from None
    return ServedActor(answer, sealed, backend, support)
