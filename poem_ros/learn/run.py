"""
Bags → run directory: the one job `poem fit` and the learner node both run (:func:`fit_bags`).

The run directory is built under ``RUN.partial`` (where a checkpoint lets an interrupted fit
resume) and renamed to ``RUN`` only when every file is written, so nothing half-finished ever looks
like a run. A fit holds an exclusive lock on ``RUN.partial`` while it writes there: a second fit
into the same place fails at once ("in use") instead of mixing its files with the first one's
(:mod:`~poem_ros.learn.run_dirs`, which also lists the unfinished runs a fit can resume).

A run that cannot be written (a full disk, a read-only directory) is a :class:`RunError` naming the
directory and the cause (:func:`write_failure`), never a bare ``OSError``.
"""

from __future__ import annotations

from collections.abc import Callable
import errno
import math
import os
from pathlib import Path
from typing import Any, TYPE_CHECKING

from poem_ros.bags import read_transitions
from poem_ros.baselines.settings import OFFLINE_RL
from poem_ros.core.dataset import Transitions
from poem_ros.envs.systems import make_system, unread_limits
from poem_ros.errors import ConfigError, PoemError, RunError, UsageError
from poem_ros.learn.estimators import estimator, Hooks
from poem_ros.learn.judge import Judge
from poem_ros.learn.objective import Log, no_log
from poem_ros.learn.onnx_actor import export_onnx
from poem_ros.learn.run_dirs import LOCK, locked, partial_of
from poem_ros.learn.run_seal import write_gate_states, write_summary
from poem_ros.learn.signing import key_warning, read_key
from poem_ros.learn.summary import RunSummary
from poem_ros.learn.support import write_support
import torch

if TYPE_CHECKING:
    from poem_ros.learn.sections import ReadsRunSections

__all__ = ['fit_run', 'fit_bags', 'fit_data', 'refuse_existing', 'progress_figures',
           'limit_threads', 'write_failure']


def limit_threads(threads: int = 2) -> None:
    """Cap torch's threads (a fit shares this machine with the nodes and other fits)."""
    torch.set_num_threads(max(1, min(threads, torch.get_num_threads())))


def progress_figures(row: dict[str, Any]) -> dict[str, float]:
    """
    Return what progress displays show of a metrics row.

    Ĵ and |∇| of an optimiser step, or a baseline's losses.
    """
    if 'j_hat' in row:
        return {'j_hat': row['j_hat'], 'grad_norm': row['grad_norm']}
    return {k: v for k, v in row.items() if k.endswith('loss')}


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


def fit_run(setup: ReadsRunSections, data: Transitions, out: Path, seed: int,
            log: Log = no_log, on_iteration: Callable[[dict[str, Any]], None] | None = None,
            should_stop: Callable[[], bool] | None = None, sources: list[str] | None = None,
            restart: bool = False, judge: bool = False) -> dict[str, Any]:
    """
    Run the whole offline job on these transitions into a run directory; return its summary.

    The summary is what the run's summary.json holds: a :class:`~poem_ros.learn.summary.RunSummary`
    and the seal of its files. An unfinished fit of the same config, data and seed in
    ``RUN.partial`` resumes from its checkpoint; one of anything else is refused unless
    ``restart`` (which discards that checkpoint). A run that cannot be written (full disk,
    read-only) is a RunError naming the directory and the cause.
    """
    out = Path(out)
    if out.exists():
        raise RunError(f'run directory {out} exists already; choose another --out or remove it')
    key = signing_key_of(setup, out, log)
    judged = judge_of(setup) if judge else None
    partial = partial_of(out)
    try:
        with locked(partial):
            if restart:
                (partial / 'checkpoint.pt').unlink(missing_ok=True)
            fitted = estimator(setup.method).fit(
                setup, data, partial, seed, Hooks(log, on_iteration, should_stop, judged)
            )
            run = RunSummary(method=setup.method, seed=seed, system=setup.system.name,
                             transitions=len(data), episodes=data.num_episodes,
                             sources=sources or [], fit=fitted)
            write_gate_states(partial, data.states, data.next_states, seed)
            write_support(partial, data.states, data.next_states,
                          tuple(make_system(setup).angles), seed)
            export_onnx(partial, setup, log)
            summary = _finish_run(partial, out, run, key)
    except (PoemError, InterruptedError):  # ours, or a stop: both say what they are
        raise
    except OSError as exc:  # a full disk, a read-only directory: one line naming both
        kept = f'; what was written stays in {partial}' if partial.is_dir() else ''
        raise RunError(write_failure(out.parent, exc) + kept) from exc
    if fitted.j_hat is not None and not math.isfinite(fitted.j_hat):
        log('warning: final Ĵ is not finite')
    return summary


def fit_bags(
    setup: ReadsRunSections,
    bags: list[Path],
    out: Path | Callable[[Transitions], Path],
    seed: int,
    log: Log = no_log,
    on_iteration: Callable[[dict[str, Any]], None] | None = None,
    should_stop: Callable[[], bool] | None = None,
    restart: bool = False,
    threads: int = 2,
    cache: Path | None = None,
) -> dict[str, Any]:
    """
    Read the bags and fit them into ``out``: what the learner node runs.

    ``out`` may be a function of the transitions read that returns the run directory (the
    learner's: an unfinished run of this very fit to resume, else a new one). ``cache``: the
    folder the bags' transitions are kept in once read (:mod:`poem_ros.bags.cache`).
    """
    if not callable(out):
        refuse_existing(out)
    data = read_transitions(list(bags), setup, cache=cache)
    if callable(out):
        out = out(data)
    return fit_data(setup, data, bags, out, seed, log, on_iteration, should_stop, restart, threads)


def judge_of(setup: ReadsRunSections) -> Judge:
    """
    Return the judge of ``setup``'s candidate actors (poem fit --judge), or refuse at once.

    Only a method with Ĵ on a system with a simulator can be judged.
    """
    if setup.method in OFFLINE_RL:
        raise UsageError(
            f'--judge compares Ĵ with the truth; {setup.method} has no Ĵ (judge its run with'
            ' poem evaluate)'
        )
    return Judge(make_system(setup))


def refuse_existing(out: Path) -> None:
    """
    Refuse a run directory that exists already, before the bags are read.

    fit_run checks again, for races.
    """
    if Path(out).exists():
        raise RunError(f'run directory {out} exists already; choose another --out or remove it')


def fit_data(
    setup: ReadsRunSections,
    data: Transitions,
    bags: list[Path],
    out: Path,
    seed: int,
    log: Log = no_log,
    on_iteration: Callable[[dict[str, Any]], None] | None = None,
    should_stop: Callable[[], bool] | None = None,
    restart: bool = False,
    threads: int = 2,
    judge: bool = False,
) -> dict[str, Any]:
    """Cap torch at ``threads`` threads and fit the transitions read from ``bags`` into ``out``."""
    log(f'fitting {len(data)} transitions ({data.num_episodes} episodes) into {out}')
    unread = unread_limits(setup)
    if unread is not None:
        log(f'warning: {unread}')
    limit_threads(threads)
    return fit_run(
        setup, data, out, seed, log, on_iteration, should_stop, [str(b) for b in bags], restart,
        judge
    )


def signing_key_of(setup: ReadsRunSections, out: Path, log: Log = no_log) -> bytes | None:
    """
    Return learner.signing_key's key (None when runs are not signed).

    Refused inside the directory runs are written to: whoever reads the runs would read the key.
    A key file readable by group or others is said on ``log`` (the warning the policy server
    gives for the same mode of policy_server.trusted_key).
    """
    if not setup.learner.signing_key:
        return None
    path = Path(setup.learner.signing_key).expanduser()
    if path.resolve().is_relative_to(out.parent.resolve()):
        raise ConfigError(
            f'learner.signing_key {path} lies inside {out.parent}, where the runs are written:'
            ' keep the key outside it'
        )
    key = read_key(path, 'learner.signing_key')
    loose = key_warning(path)
    if loose is not None:
        log(f'warning: learner.signing_key {loose}')
    return key


def _finish_run(partial: Path, out: Path, run: RunSummary, key: bytes | None) -> dict[str, Any]:
    """
    Write summary.json with the SHA-256 of the files consumers read (signed, with a key).

    Drop the checkpoint and the lock file, rename RUN.partial to RUN, and return what
    summary.json holds.
    """
    summary = write_summary(partial, run.as_json(), out.name, key)
    (partial / 'checkpoint.pt').unlink(missing_ok=True)
    (partial / LOCK).unlink(missing_ok=True)
    if out.exists():
        raise RunError(
            f'run directory {out} appeared while fitting; the finished fit stays in {partial}'
        )
    os.replace(partial, out)
    return summary
