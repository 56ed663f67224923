"""
A run's actor as ``actor.onnx``: exported with its deployment contract, and run by onnxruntime.

:func:`export_onnx` rebuilds the actor from the very bytes of ``actor.state.pt`` the policy server
serves (:func:`~poem_ros.learn.actor_gate.rebuild_actor`), exports it with torch's
torch.export-based ONNX exporter (float64 state in, float64 action out, a dynamic batch),
writes the :class:`~poem_ros.learn.contract.Contract` into the model's metadata, and writes the
file only once onnxruntime answers what torch answers on the run's probe and logged states. The
file is optional: where anything fails (the onnx packages missing, the exporter, the parity
check, the disk) one line says why and the run is complete without it. :class:`OnnxActor` is its
reader: an onnxruntime session from the bytes, its signature and contract checked.

onnx, onnxruntime and onnxscript are optional dependencies (the extra ``poem_ros[onnx]``):
imported where they are used, so the package imports without them.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
import contextlib
import hashlib
import io
import logging
from pathlib import Path
from typing import Any, TYPE_CHECKING
import warnings

import numpy as np
from poem_ros.atomic import atomic_write_bytes
from poem_ros.envs.systems import make_system
from poem_ros.errors import RunError
from poem_ros.learn.actor_gate import probe_states, rebuild_actor
from poem_ros.learn.contract import Contract, contract_of
from poem_ros.learn.onnx_graph import check_graph, parse_model
from poem_ros.learn.run_seal import gate_arrays, GATE_STATES
import torch

if TYPE_CHECKING:
    from poem_ros.bags.sections import ReadsBagSections
    from poem_ros.envs.base import System

__all__ = ['ONNX_FILE', 'PARITY_TOL', 'PARITY_TOL_FLOAT32', 'EXPORTED_FROM', 'export_onnx',
           'onnx_bytes', 'OnnxActor', 'parity_tolerance']

ONNX_FILE = 'actor.onnx'
PARITY_TOL = 1e-6
"""Largest |ONNX − torch| action allowed for a float64 actor."""
PARITY_TOL_FLOAT32 = 1e-5
"""The same per unit of the largest |action|, for an actor computing in float32 (d3rlpy's)."""
EXPORTED_FROM = ('config.yaml', 'actor.state.pt', 'actor.pt2')
"""The run's files whose SHA-256 the contract lists (those present)."""
_INSTALL = 'pip install "poem_ros[onnx]" (onnx, onnxruntime, onnxscript)'


def export_onnx(run: Path, setup: ReadsBagSections, log: Callable[[str], None]) -> bool:
    """
    Write ``run``/actor.onnx with its contract; return whether it was written.

    Never a partial file, nor one left from an earlier attempt: on any failure the file is absent
    and one line ``actor.onnx not written: <reason>`` goes to ``log``.
    """
    target = Path(run) / ONNX_FILE
    try:
        atomic_write_bytes(target, onnx_bytes(Path(run), setup))
    except Exception as exc:  # noqa: BLE001 - optional file: any failure is one line, no file
        with contextlib.suppress(OSError):
            target.unlink(missing_ok=True)
        log(f'actor.onnx not written: {_reason(exc)}')
        return False
    return True


def _reason(exc: BaseException) -> str:
    """Return one line of at most 300 characters saying what went wrong."""
    text = ' '.join(str(exc).split())
    if not isinstance(exc, RunError):
        text = f'{type(exc).__name__}: {text}' if text else type(exc).__name__
    return text if len(text) <= 300 else text[:299] + '…'


def onnx_bytes(run: Path, setup: ReadsBagSections) -> bytes:
    """
    Return the bytes of ``run``'s actor.onnx, checked against torch on the run's states.

    RunError if onnxruntime's answers differ from the torch actor's by more than the tolerance.
    """
    module = rebuild_actor((run / 'actor.state.pt').read_bytes()).eval()
    files = {name: hashlib.sha256((run / name).read_bytes()).hexdigest()
             for name in EXPORTED_FROM if (run / name).is_file()}
    contract = contract_of(setup, files)
    data = _with_metadata(_export(module, contract.state_dim), contract.to_metadata())
    states = _parity_states(run, make_system(setup))
    with torch.no_grad():
        want = module(torch.as_tensor(states, dtype=torch.float64)).numpy()
    got = OnnxActor(data, run / ONNX_FILE)(states)
    if got.shape != want.shape:
        raise RunError(f'the ONNX actor answers shape {got.shape}, torch {want.shape}')
    diff, tol = float(np.max(np.abs(got - want))), parity_tolerance(module, want)
    if not diff <= tol:
        raise RunError(f'the ONNX actor differs from the torch actor by {diff:.3g} on'
                       f' {len(states)} states (more than {tol:.3g})')
    return data


def parity_tolerance(module: torch.nn.Module, want: np.ndarray) -> float:
    """Return :data:`PARITY_TOL`, or the float32 one where the actor holds float32 tensors."""
    tensors = [*module.parameters(), *module.buffers()]
    if all(t.dtype == torch.float64 for t in tensors if t.is_floating_point()):
        return PARITY_TOL
    finite = want[np.isfinite(want)]
    return PARITY_TOL_FLOAT32 * (1.0 + (float(np.abs(finite).max()) if finite.size else 0.0))


def _parity_states(run: Path, system: System) -> np.ndarray:
    """Return the state box's probe states and the run's logged (s, s′), where it keeps them."""
    sets = [probe_states(*system.state_box())]
    if (run / GATE_STATES).is_file():
        sets += gate_arrays((run / GATE_STATES).read_bytes(), str(run / GATE_STATES),
                            system.state_dim)
    return np.vstack(sets)


@contextlib.contextmanager
def _quiet() -> Iterator[None]:
    """Silence the exporter: its warnings, its log lines and anything it prints."""
    logger = logging.getLogger('torch.onnx')
    level = logger.level
    logger.setLevel(logging.ERROR)
    try:
        with (warnings.catch_warnings(), contextlib.redirect_stdout(io.StringIO()),
              contextlib.redirect_stderr(io.StringIO())):
            warnings.simplefilter('ignore')
            yield
    finally:
        logger.setLevel(level)


def _export(module: torch.nn.Module, state_dim: int) -> Any:
    """Return the ONNX ModelProto of ``module``: float64 ``state`` (batch, ds) to ``action``."""
    try:
        import onnxscript  # noqa: F401 - the exporter needs it; missing: say what to install
    except ImportError as exc:
        raise RunError(f'the ONNX exporter needs onnxscript: {_INSTALL} ({exc})') from None
    example = torch.zeros(2, state_dim, dtype=torch.float64)
    batch = torch.export.Dim('batch', min=1, max=1 << 20)
    with _quiet(), torch.no_grad():
        program = torch.onnx.export(
            module, (example,), None, dynamo=True, input_names=['state'],
            output_names=['action'], dynamic_shapes=({0: batch},), verbose=False,
        )
    return program.model_proto


def _with_metadata(model: Any, metadata: dict[str, str]) -> bytes:
    """Return ``model`` serialised with ``metadata`` as its metadata_props (replacing the same)."""
    try:
        import onnx  # optional dependency: only an export needs it
    except ImportError as exc:
        raise RunError(f'writing actor.onnx needs onnx: {_INSTALL} ({exc})') from None
    kept = [p for p in model.metadata_props if p.key not in metadata]
    del model.metadata_props[:]
    model.metadata_props.extend(kept)
    onnx.helper.set_model_props(model, metadata)
    return model.SerializeToString()


class OnnxActor:
    """An actor.onnx's session: raw states (n, ds) float64 in, actions (n, da) out."""

    contract: Contract
    state_dim: int
    action_dim: int

    def __init__(self, data: bytes, where: str | Path) -> None:
        """
        Open an onnxruntime session on ``data`` (one thread, CPU), contract and graph checked.

        ``where`` names the file in every RunError: bytes that are not ONNX, a missing or bad
        contract, a graph that is not one the exporter makes
        (:func:`~poem_ros.learn.onnx_graph.check_graph`: operators, shapes, sizes), an input other
        than one float64 ``state`` of (batch, ds), an output other than one float64 ``action``.
        """
        try:
            import onnxruntime  # optional dependency: only a served actor.onnx needs it
        except ImportError as exc:
            raise RunError(f'{where}: running actor.onnx needs onnxruntime: {_INSTALL}'
                           f' ({exc})') from None
        model = parse_model(data, where)
        try:
            self.contract = Contract.from_metadata({p.key: p.value for p in model.metadata_props})
        except RunError as exc:
            raise RunError(f'{where}: {exc}'[:300]) from None
        check_graph(model, where, self.contract.state_dim, self.contract.action_dim)
        options = onnxruntime.SessionOptions()
        options.intra_op_num_threads = 1
        options.inter_op_num_threads = 1
        options.log_severity_level = 3
        try:
            session = onnxruntime.InferenceSession(
                bytes(data), options, providers=['CPUExecutionProvider']
            )
        except Exception as exc:  # noqa: BLE001 - onnxruntime's own errors: the file is unusable
            raise RunError(f'{where} is not an ONNX model onnxruntime can run: {_reason(exc)}'
                           [:300]) from None
        self.state_dim, self.action_dim = self._signature(session, where)
        self._session = session
        self._input = session.get_inputs()[0].name
        self._outputs = [session.get_outputs()[0].name]

    def _signature(self, session: Any, where: str | Path) -> tuple[int, int]:
        """Return (ds, da) if the model takes one float64 ``state`` and answers one ``action``."""
        ins, outs = session.get_inputs(), session.get_outputs()
        ds, da = self.contract.state_dim, self.contract.action_dim
        if [(i.name, i.type) for i in ins] != [('state', 'tensor(double)')] or len(
                ins[0].shape) != 2 or ins[0].shape[1] != ds:
            raise RunError(f'{where} takes {[(i.name, i.type, i.shape) for i in ins]}'[:200]
                           + f", not one 'state' tensor(double) of shape [batch, {ds}]")
        if [(o.name, o.type) for o in outs] != [('action', 'tensor(double)')] or len(
                outs[0].shape) != 2 or outs[0].shape[1] != da:
            raise RunError(f'{where} answers {[(o.name, o.type, o.shape) for o in outs]}'[:200]
                           + f", not one 'action' tensor(double) of shape [batch, {da}]")
        return ds, da

    def __call__(self, states: np.ndarray) -> np.ndarray:
        """Return the actions (n, da) of raw states (n, ds), float64."""
        x = np.ascontiguousarray(states, dtype=np.float64)
        return self._session.run(self._outputs, {self._input: x})[0]
