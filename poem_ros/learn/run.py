"""
Bags → run directory: the one job `poem fit` and the learner node both run (:func:`fit_bags`).

The run directory is built under ``RUN.partial`` (where a checkpoint lets an interrupted fit
resume) and renamed to ``RUN`` only when every file is written, so nothing half-finished ever looks
like a run. A fit holds an exclusive lock on ``RUN.partial`` while it writes there: a second fit
into the same place fails at once ("in use") instead of mixing its files with the first one's.

A run that cannot be written (a full disk, a read-only directory) is a :class:`RunError` naming the
directory and the cause (:func:`write_failure`), never a bare ``OSError``. The unfinished runs of a
directory are listed by :func:`unfinished_runs`, each with the identity of its checkpoint's fit, so
a fit of the same config, data and seed can resume it.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass
import errno
import fcntl
import math
import os
from pathlib import Path
from typing import Any

from poem_ros.atomic import atomic_write_json
from poem_ros.core.dataset import Transitions
from poem_ros.errors import ConfigError, PoemError, RunError
from poem_ros.learn.estimators import estimator, Hooks
from poem_ros.learn.objective import Log, no_log
from poem_ros.learn.run_seal import seal_files, write_gate_states
from poem_ros.learn.signing import read_key
from poem_ros.settings import Setup

__all__ = ['fit_run', 'fit_bags', 'progress_figures', 'limit_threads', 'partial_of', 'locked',
           'write_failure', 'Unfinished', 'unfinished_runs']


def partial_of(out: Path) -> Path:
    """Where a run is built before it is complete: ``RUN.partial``."""
    return out.with_name(out.name + '.partial')


def limit_threads(threads: int = 2) -> None:
    """Cap torch's threads (a fit shares this machine with the nodes and other fits)."""
    import torch
    torch.set_num_threads(max(1, min(threads, torch.get_num_threads())))


def progress_figures(row: dict[str, Any]) -> dict[str, float]:
    """
    Return what progress displays show of a metrics row.

    Ĵ and |∇| of an optimiser step, or a baseline's losses.
    """
    if 'j_hat' in row:
        return {'j_hat': row['j_hat'], 'grad_norm': row['grad_norm']}
    return {k: v for k, v in row.items() if k.endswith('loss')}


LOCK = '.lock'
"""The lock file inside RUN.partial (removed before the rename, so a finished run holds only its
files)."""


@contextmanager
def locked(partial: Path) -> Iterator[None]:
    """
    Hold an exclusive lock on ``partial`` (created if need be) for the block.

    RunError at once if another process holds it.
    """
    partial.mkdir(parents=True, exist_ok=True)
    fd = os.open(partial / LOCK, os.O_RDWR | os.O_CREAT, 0o644)
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            owner = os.pread(fd, 64, 0).decode(errors='replace').strip() or 'another process'
            raise RunError(
                f'{partial} is in use by another fit ({owner}); wait for it or choose another '
                '--out'
            ) from None
        os.ftruncate(fd, 0)
        os.pwrite(fd, f'pid {os.getpid()}'.encode(), 0)
        yield
    finally:
        os.close(fd)


_CAUSES = {
    errno.ENOSPC: 'the disk is full',
    errno.EDQUOT: 'the disk quota is used up',
    errno.EROFS: 'the file system is read-only',
    errno.EACCES: 'permission denied',
    errno.EPERM: 'permission denied',
    errno.EFBIG: "a file exceeds the process's file-size limit, ulimit -f",
}


def write_failure(directory: Path, exc: OSError) -> str:
    """
    Return one line naming the directory a run could not be written into and the cause.

    The cause in words for a full disk, a read-only file system or a missing permission, with the
    system's message and the file.
    """
    cause = _CAUSES.get(exc.errno or 0, 'the write failed')
    where = f', {Path(exc.filename).name}' if exc.filename else ''
    return f'cannot write the run into {directory}: {cause} ({exc.strerror or exc}{where})'


def fit_run(setup: Setup, data: Transitions, out: Path, seed: int, log: Log = no_log,
            on_iteration: Callable[[dict[str, Any]], None] | None = None,
            should_stop: Callable[[], bool] | None = None, sources: list[str] | None = None,
            restart: bool = False) -> dict[str, Any]:
    """
    Run the whole offline job on these transitions into a run directory; return the summary.

    The summary is also the run's summary.json.

    An unfinished fit of the same config, data and seed in ``RUN.partial`` resumes from its
    checkpoint; one of anything else is refused unless ``restart`` (which discards that
    checkpoint). A run that cannot be written (full disk, read-only) is a RunError naming the
    directory and the cause.
    """
    out = Path(out)
    if out.exists():
        raise RunError(f'run directory {out} exists already; choose another --out or remove it')
    key = signing_key_of(setup, out)
    partial = partial_of(out)
    try:
        with locked(partial):
            if restart:
                (partial / 'checkpoint.pt').unlink(missing_ok=True)
            fitted = estimator(setup.method).fit(
                setup, data, partial, seed, Hooks(log, on_iteration, should_stop)
            )
            summary = {
                'method': setup.method,
                'seed': seed,
                'system': setup.system.name,
                'transitions': len(data),
                'episodes': data.num_episodes,
                'sources': sources or [],
                **fitted,
            }
            write_gate_states(partial, data.states, data.next_states, seed)
            _finish_run(partial, out, summary, key)
    except (PoemError, InterruptedError):  # ours, or a stop: both say what they are
        raise
    except OSError as exc:  # a full disk, a read-only directory: one line naming both
        kept = f'; what was written stays in {partial}' if partial.is_dir() else ''
        raise RunError(write_failure(out.parent, exc) + kept) from exc
    if summary['j_hat'] is not None and not math.isfinite(summary['j_hat']):
        log('warning: final Ĵ is not finite')
    return summary


def fit_bags(
    setup: Setup,
    bags: list[Path],
    out: Path | Callable[[Transitions], Path],
    seed: int,
    log: Log = no_log,
    on_iteration: Callable[[dict[str, Any]], None] | None = None,
    should_stop: Callable[[], bool] | None = None,
    read: Callable[[list[Path], Setup], Transitions] | None = None,
    restart: bool = False,
    threads: int = 2,
) -> dict[str, Any]:
    """
    Read the bags (``read``, default :func:`~poem_ros.bags.read_transitions`).

    Cap torch at ``threads`` threads and fit them into ``out``: what `poem fit` and the learner
    node run. ``out`` may be a function of the transitions read that returns the run directory (the
    learner's: an unfinished run of this very fit to resume, else a new one).
    """
    if not callable(out) and Path(out).exists():
        # refused before reading the bags (fit_run checks again, for races)
        raise RunError(f'run directory {out} exists already; choose another --out or remove it')
    if read is None:
        from poem_ros.bags import read_transitions as read
    data = read(list(bags), setup)
    if callable(out):
        out = out(data)
    log(f'fitting {len(data)} transitions ({data.num_episodes} episodes) into {out}')
    limit_threads(threads)
    return fit_run(
        setup, data, out, seed, log, on_iteration, should_stop, [str(b) for b in bags], restart
    )


@dataclass(frozen=True)
class Unfinished:
    """An unfinished run (``RUN.partial``) found in a directory of runs."""

    run: Path
    """The run it becomes when finished (``RUN``, without ``.partial``)."""
    state: str
    """What it holds, in words: a checkpoint of iteration N, no checkpoint, in use by pid N."""
    identity: str | None = None
    """The fit identity (config, data, seed) of its checkpoint; None without a readable one."""
    in_use: bool = False

    def describe(self) -> str:
        """Return one line: the partial directory and its state."""
        return f'{partial_of(self.run)} ({self.state})'


def _holder(partial: Path) -> str | None:
    """Return who holds the lock of ``partial`` ('pid N'), or None when no fit writes there."""
    try:
        fd = os.open(partial / LOCK, os.O_RDONLY)
    except OSError:
        return None
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        return os.pread(fd, 64, 0).decode(errors='replace').strip() or 'another process'
    finally:
        os.close(fd)
    return None


def _inspect(partial: Path) -> Unfinished:
    """Return what an unfinished run holds; its checkpoint read weights-only, never run."""
    run = partial.with_name(partial.name.removesuffix('.partial'))
    owner = _holder(partial)
    if owner is not None:
        return Unfinished(run, f'in use by another fit, {owner}', in_use=True)
    checkpoint = partial / 'checkpoint.pt'
    if not checkpoint.is_file():
        files = [p for p in partial.iterdir() if p.name != LOCK]
        return Unfinished(run, 'no checkpoint: nothing to resume' if files else 'empty')
    import torch
    try:
        blob = torch.load(str(checkpoint), weights_only=True, map_location='cpu')
        return Unfinished(run, f"checkpoint of iteration {int(blob['iteration'])}",
                          str(blob['identity']))
    # a corrupt or crafted file: say so, keep it for inspection
    except Exception as exc:  # noqa: BLE001
        first = str(exc).splitlines()[0][:120] if str(exc) else ''
        return Unfinished(run, f'checkpoint unreadable: {type(exc).__name__}: {first}')


def unfinished_runs(directory: Path) -> list[Unfinished]:
    """
    Return the unfinished runs (``*.partial`` directories) in ``directory``, sorted.

    None when it does not exist; RunError when it cannot be read.
    """
    if not directory.is_dir():
        return []
    try:
        return [_inspect(p) for p in sorted(directory.glob('*.partial')) if p.is_dir()]
    except OSError as exc:
        raise RunError(f'cannot read the unfinished runs in {directory}: '
                       f'{exc.strerror or exc}') from None


def signing_key_of(setup: Setup, out: Path) -> bytes | None:
    """
    Return learner.signing_key's key (None when runs are not signed).

    Refused inside the directory runs are written to: whoever reads the runs would read the key.
    """
    if not setup.learner.signing_key:
        return None
    path = Path(setup.learner.signing_key).expanduser()
    if path.resolve().is_relative_to(out.parent.resolve()):
        raise ConfigError(
            f'learner.signing_key {path} lies inside {out.parent}, where the runs are written:'
            ' keep the key outside it'
        )
    return read_key(path, 'learner.signing_key')


def _finish_run(partial: Path, out: Path, summary: dict[str, Any], key: bytes | None) -> None:
    """
    Write summary.json with the SHA-256 of the files consumers read (signed, with a key).

    Drop the checkpoint and the lock file, and rename RUN.partial to RUN.
    """
    summary.update(seal_files(partial, out.name, key))
    atomic_write_json(partial / 'summary.json', summary)
    (partial / 'checkpoint.pt').unlink(missing_ok=True)
    (partial / LOCK).unlink(missing_ok=True)
    if out.exists():
        raise RunError(
            f'run directory {out} appeared while fitting; the finished fit stays in {partial}'
        )
    os.replace(partial, out)
