"""
Bags → run directory: the one job `poem fit` and the learner node both run (:func:`fit_bags`).

The run directory is built under ``RUN.partial`` (where a checkpoint lets an interrupted fit
resume) and renamed to ``RUN`` only when every file is written, so nothing half-finished ever looks
like a run. A fit holds an exclusive lock on ``RUN.partial`` while it writes there: a second fit
into the same place fails at once ("in use") instead of mixing its files with the first one's.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from contextlib import contextmanager
import fcntl
import hashlib
import math
import os
from pathlib import Path
from typing import Any

from poem_ros.atomic import atomic_write_json
from poem_ros.core.dataset import Transitions
from poem_ros.errors import RunError
from poem_ros.learn.estimators import estimator, Hooks
from poem_ros.learn.objective import Log, no_log
from poem_ros.settings import Setup

__all__ = ['fit_run', 'fit_bags', 'progress_figures', 'limit_threads', 'partial_of', 'locked']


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


def fit_run(setup: Setup, data: Transitions, out: Path, seed: int, log: Log = no_log,
            on_iteration: Callable[[dict[str, Any]], None] | None = None,
            should_stop: Callable[[], bool] | None = None, sources: list[str] | None = None,
            restart: bool = False) -> dict[str, Any]:
    """
    Run the whole offline job on these transitions into a run directory; return the summary.

    The summary is also the run's summary.json.

    An unfinished fit of the same config, data and seed in ``RUN.partial`` resumes from its
    checkpoint; one of anything else is refused unless ``restart`` (which discards that
    checkpoint).
    """
    out = Path(out)
    if out.exists():
        raise RunError(f'run directory {out} exists already; choose another --out or remove it')
    partial = partial_of(out)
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
        _finish_run(partial, out, summary)
    if summary['j_hat'] is not None and not math.isfinite(summary['j_hat']):
        log('warning: final Ĵ is not finite')
    return summary


def fit_bags(
    setup: Setup,
    bags: list[Path],
    out: Path,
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
    node run.
    """
    if Path(out).exists():  # refused before reading the bags (fit_run checks again, for races)
        raise RunError(f'run directory {out} exists already; choose another --out or remove it')
    if read is None:
        from poem_ros.bags import read_transitions as read
    data = read(list(bags), setup)
    log(f'fitting {len(data)} transitions ({data.num_episodes} episodes) into {out}')
    limit_threads(threads)
    return fit_run(
        setup, data, out, seed, log, on_iteration, should_stop, [str(b) for b in bags], restart
    )


def _finish_run(partial: Path, out: Path, summary: dict[str, Any]) -> None:
    """
    Write summary.json (with the SHA-256 of the actor files).

    Drop the checkpoint and the lock file, and rename RUN.partial to RUN.
    """
    summary['files'] = {name: hashlib.sha256((partial / name).read_bytes()).hexdigest()
                        for name in ('actor.pt2', 'actor.state.pt') if (partial / name).is_file()}
    atomic_write_json(partial / 'summary.json', summary)
    (partial / 'checkpoint.pt').unlink(missing_ok=True)
    (partial / LOCK).unlink(missing_ok=True)
    if out.exists():
        raise RunError(
            f'run directory {out} appeared while fitting; the finished fit stays in {partial}'
        )
    os.replace(partial, out)
