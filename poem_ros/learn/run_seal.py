"""
A run's seal, and reading a run back as one trusted whole.

summary.json lists the SHA-256 of every file a consumer reads (config.yaml, actor.state.pt,
actor.pt2, actor.onnx, gate_states.npz, support.npz), and with ``learner.signing_key`` a
signature over them (:mod:`~poem_ros.learn.signing`). :func:`read_sealed_run` reads each listed
file once, following symlinks but refusing any whose real place is outside the trusted root,
that is not a regular file or that is larger than its cap, and checks its bytes against the
hash: the caller rebuilds from those same bytes, so a file swapped after the check is never the
one used.
"""

from __future__ import annotations

from dataclasses import dataclass
import hashlib
import json
from pathlib import Path
import re
from typing import Any

import numpy as np
from poem_ros import regular_files
from poem_ros.atomic import atomic_write_json
from poem_ros.bounded_npz import read_npz
from poem_ros.errors import RunError
from poem_ros.learn.signing import sign_run, verify_run

__all__ = ['SEALED', 'GATE_STATES', 'MAX_PATH_CHARS', 'SealedRun', 'check_path_text',
           'seal_files', 'seal_run', 'write_summary', 'read_regular', 'read_sealed_run',
           'write_gate_states', 'gate_states_of', 'gate_arrays']

SEALED = ('config.yaml', 'actor.state.pt', 'actor.pt2', 'actor.onnx', 'gate_states.npz',
          'support.npz')
"""The files of a run its summary.json hashes (those present)."""
GATE_STATES = 'gate_states.npz'
GATE_SAMPLE = 256
"""Logged transitions a run keeps for the policy server's load gate."""
MAX_PATH_CHARS = 4096
"""PATH_MAX on Linux: no real run path is longer."""
SUMMARY_CAP = 16 << 20
FILE_CAP = 256 << 20
"""The largest actor file read (an MLP of our sizes is a few MB; d3rlpy's greedy head less)."""
_HEX64 = re.compile(r'[0-9a-f]{64}')
_NAME = re.compile(r'[A-Za-z0-9_.-]{1,128}')


def check_path_text(text: str, what: str) -> str:
    """Return ``text`` if it can name a file: RunError for a control character or past PATH_MAX."""
    if len(text) > MAX_PATH_CHARS:
        raise RunError(f'{what} is {len(text)} characters long (more than {MAX_PATH_CHARS}):'
                       ' refused')
    bad = next((c for c in text if ord(c) < 32 or ord(c) == 127), None)
    if bad is not None:
        raise RunError(f'{what} {text[:80]!r} holds the control character {bad!r}: refused')
    return text


def seal_files(run: Path, name: str, key: bytes | None = None) -> dict[str, Any]:
    """
    Return summary.json's ``files`` (and ``signature``, with a key) for the files in ``run``.

    ``name`` is the run's final directory name (what a signature binds it to).
    """
    files = {f: hashlib.sha256((run / f).read_bytes()).hexdigest()
             for f in SEALED if (run / f).is_file()}
    out: dict[str, Any] = {'files': files}
    if key is not None:
        out['signature'] = sign_run(name, files, key)
    return out


def write_summary(run: Path, fields: dict[str, Any], name: str,
                  key: bytes | None = None) -> dict[str, Any]:
    """
    Write ``run``'s summary.json: ``fields`` and the seal of the files in ``run``; return it.

    The one writer of summary.json. ``name`` is the run's final directory name, which the
    signature (with ``key``) binds it to.
    """
    summary = {**fields, **seal_files(run, name, key)}
    atomic_write_json(run / 'summary.json', summary)
    return summary


def seal_run(run: Path, key: bytes | None = None, **summary: Any) -> Path:
    """
    Write ``run``'s summary.json: ``summary`` and the seal of the files in it (signed with a key).

    For a run built outside `poem fit` (``poem bench ros``'s actor, a hand-made one).
    """
    write_summary(run, summary, run.name, key)
    return run


def read_regular(path: Path, root: Path, cap: int) -> bytes:
    """
    Return the bytes of ``path`` if it is a regular file of at most ``cap`` bytes inside ``root``.

    Opened without blocking (a FIFO cannot hang it) and checked on the open descriptor, so what is
    checked is what is read (:func:`poem_ros.regular_files.read_regular`, with RunError).
    """
    return regular_files.read_regular(path, cap, root, RunError)


@dataclass(frozen=True)
class SealedRun:
    """A run read whole: its summary, the bytes of each sealed file, whether it was signed."""

    run: Path
    summary: dict[str, Any]
    data: dict[str, bytes]
    signed: bool

    def sha(self, name: str) -> str:
        """Return the SHA-256 summary.json lists (and the bytes matched) for ``name``."""
        return self.summary['files'][name]


def _listed_files(summary: Any, where: Path) -> dict[str, str]:
    """Return summary.json's ``files``: file names to SHA-256 hex, actor.state.pt among them."""
    files = summary.get('files') if isinstance(summary, dict) else None
    if not isinstance(files, dict) or 'actor.state.pt' not in files:
        raise RunError(
            f'{where} lists no SHA-256 of actor.state.pt: a run is trusted only with the hashes'
            ' `poem fit` and the learner write (refit it)'
        )
    for name, sha in files.items():
        if not (isinstance(name, str) and _NAME.fullmatch(name) and name not in ('.', '..')
                and isinstance(sha, str) and _HEX64.fullmatch(sha)):
            raise RunError(f'{where}: {str(name)[:80]!r} is not a file name with a SHA-256')
    return files


def read_sealed_run(path: str | Path, root: Path | None = None,
                    key: bytes | None = None) -> SealedRun:
    """
    Read a run (its directory, or a file in it) whole, or refuse it with a RunError.

    Every file is inside ``root`` (default: the run directory itself), every hash matches and,
    with ``key``, the signature verifies.
    """
    text = check_path_text(str(path), 'run path')
    p = Path(text)
    try:
        run = p if p.is_dir() else p.parent
    except OSError as exc:
        raise RunError(f'cannot look at {text[:200]}: {exc.strerror or exc}') from None
    base = (root if root is not None else run).resolve()
    if not (run / 'summary.json').exists():
        raise RunError(
            f'{run} has no summary.json: not a finished run (a run is trusted only with the file'
            ' hashes `poem fit` and the learner write in it)'
        )
    try:
        summary = json.loads(read_regular(run / 'summary.json', base, SUMMARY_CAP))
    except ValueError as exc:
        raise RunError(f'{run}/summary.json is not JSON: {exc}') from None
    files = _listed_files(summary, run / 'summary.json')
    if key is not None:
        verify_run(summary, run.resolve().name, key)
    data: dict[str, bytes] = {}
    for name, sha in files.items():
        data[name] = read_regular(run / name, base, FILE_CAP)
        if hashlib.sha256(data[name]).hexdigest() != sha:
            raise RunError(
                f'{run / name} does not match the SHA-256 its summary.json lists (changed after'
                ' the learner wrote the run): the run is refused whole'
            )
    return SealedRun(run, summary, data, key is not None)


def write_gate_states(run: Path, states: np.ndarray, next_states: np.ndarray, seed: int) -> None:
    """Keep a seeded sample of logged transitions (s, s′) for the load gate: gate_states.npz."""
    rng = np.random.default_rng(seed)
    pick = np.sort(rng.choice(len(states), size=min(GATE_SAMPLE, len(states)), replace=False))
    np.savez(run / GATE_STATES, states=np.asarray(states, dtype=np.float64)[pick],
             next_states=np.asarray(next_states, dtype=np.float64)[pick])


def gate_states_of(sealed: SealedRun, state_dim: int) -> tuple[np.ndarray, np.ndarray] | None:
    """Return a run's logged (s, s′) sample for the gate, validated; None if it keeps none."""
    raw = sealed.data.get(GATE_STATES)
    if raw is None:
        return None
    return gate_arrays(raw, str(sealed.run / GATE_STATES), state_dim)


def gate_arrays(raw: bytes, where: str, state_dim: int) -> tuple[np.ndarray, np.ndarray]:
    """
    Return the (s, s′) of a gate_states.npz's bytes, read bounded and validated.

    Through :func:`~poem_ros.bounded_npz.read_npz` (headers first, no pickles, a size and a
    compression cap): RunError naming ``where`` for anything but up to four times
    :data:`GATE_SAMPLE` finite float64 rows of ``state_dim``, twice.
    """
    cap = 4 * GATE_SAMPLE * max(int(state_dim), 1)
    arrays = read_npz(raw, where, {'states': np.float64, 'next_states': np.float64}, cap)
    states, nxt = arrays['states'], arrays['next_states']
    ok = (states.shape == nxt.shape and states.ndim == 2 and states.shape[1] == state_dim
          and 0 < len(states) <= 4 * GATE_SAMPLE
          and np.all(np.isfinite(states)) and np.all(np.isfinite(nxt)))
    if not ok:
        raise RunError(
            f'{where} holds {states.shape} {states.dtype} states (need up to'
            f' {4 * GATE_SAMPLE} finite float64 rows of {state_dim}, twice)'
        )
    return states, nxt
