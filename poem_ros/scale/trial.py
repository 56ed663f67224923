"""
One trial of a sweep or a compare.

`poem fit` and `poem evaluate` in child processes, its figures in a JSON file.

The trial writes its own result (``RUN.json`` beside the run directory) when it ends, so whoever
ran it — this process, a Ray worker, a cluster node sharing the directory — leaves the same
record, and a resumed sweep knows which trials are done. Progress (iteration, Ĵ) is read from the
fit's metrics.jsonl while it grows.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import asdict, dataclass
import json
from pathlib import Path
import time
from typing import Any

from poem_ros.atomic import atomic_write_json
from poem_ros.learn.run_dirs import partial_of
from poem_ros.scale.children import last_error_line, run_module, watch_module

__all__ = ['Trial', 'run_trial', 'result_path', 'read_result']

Report = Callable[[dict[str, Any]], None]


@dataclass(frozen=True)
class Trial:
    """
    What one trial fits and where.

    Absolute paths, so it runs the same from any working directory.
    """

    dataset: str
    bag: str
    method: str
    variant: str
    seed: int
    config: str
    run: str
    iterations: int | None = None
    cache: str | None = None
    """Where the fit keeps and finds the bag's transitions (poem fit --cache), if anywhere."""

    @property
    def label(self) -> str:
        """
        Return the method as the results table names it.

        With its config variant, when the sweep has variants.
        """
        return f'{self.method}/{self.variant}' if self.variant else self.method

    def as_dict(self) -> dict[str, Any]:
        """Plain values (for Ray Tune's param space and JSON)."""
        return asdict(self)


def result_path(trial: Trial) -> Path:
    """Where the trial's figures (or its error) land: RUN.json beside RUN."""
    run = Path(trial.run)
    return run.with_name(run.name + '.json')


def read_result(trial: Trial) -> dict[str, Any] | None:
    """
    Return the finished trial's record, or None when it has not finished.

    A half-written file is never seen.
    """
    path = result_path(trial)
    if not path.is_file():
        return None
    return json.loads(path.read_text())


def _progress_reader(metrics: Path, report: Report) -> Callable[[], None]:
    """
    Return a poll of the newest complete row of a growing metrics.jsonl.

    The row as {iteration, j_hat, …}; each poll reads only what was appended since the last one.
    """
    seen = {'offset': 0}

    def poll() -> None:
        """Report the newest complete row appended since the last poll."""
        try:
            with open(metrics, 'rb') as fh:
                fh.seek(seen['offset'])
                new = fh.read()
        except OSError:
            return
        end = new.rfind(b'\n')
        if end < 0:
            return
        seen['offset'] += end + 1
        lines = [line for line in new[:end].splitlines() if line.strip()]
        if not lines:
            return
        row = json.loads(lines[-1])
        figures = {'iteration': int(row.get('iteration', 0))}
        for key in ('j_hat', 'grad_norm', 'loss'):
            if isinstance(row.get(key), (int, float)):
                figures[key] = float(row[key])
        report(figures)
    return poll


def run_trial(trial: Trial, threads: int = 1, report: Report | None = None) -> dict[str, Any]:
    """
    Fit and evaluate; write and return the trial's record.

    A finished run from an interrupted trial is only evaluated, a partial one resumes from its
    checkpoint. The record holds its figures, or the one-line reason it failed.
    """
    run = Path(trial.run)
    run.parent.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    if not (run / 'summary.json').is_file():
        fit = [
            'fit',
            trial.bag,
            '--config',
            trial.config,
            '--method',
            trial.method,
            '--seed',
            str(trial.seed),
            '--out',
            trial.run,
            '--quiet',
        ]
        if trial.iterations is not None:
            fit += ['--iterations', str(trial.iterations)]
        if trial.cache is not None:
            fit += ['--cache', trial.cache]
        poll = (
            None if report is None else _progress_reader(partial_of(run) / 'metrics.jsonl', report)
        )
        proc = watch_module('poem_ros.cli.main', fit, threads, poll)
        if proc.returncode != 0:
            return _finish(
                trial, {'error': last_error_line(proc), 'wall_s': time.perf_counter() - t0}
            )
    wall = time.perf_counter() - t0
    summary = json.loads((run / 'summary.json').read_text())
    ev = run_module('poem_ros.cli.main', ['evaluate', trial.run, '--json'], threads)
    if ev.returncode != 0:
        return _finish(trial, {'error': last_error_line(ev), 'wall_s': wall})
    figures = json.loads(ev.stdout.strip().splitlines()[-1])
    return _finish(trial, {**figures, 'wall_s': wall, 'gradient_steps': summary['iterations'],
                           'seconds_per_iteration': summary['seconds_per_iteration'],
                           'peak_mb': summary['peak_rss_mb'], 'model_size': summary['model_size'],
                           'model_size_unit': summary['model_size_unit'],
                           'transitions': summary['transitions']})


def _finish(trial: Trial, figures: dict[str, Any]) -> dict[str, Any]:
    """Return the record with the trial's identity, written atomically beside the run."""
    record = {'dataset': trial.dataset, 'method': trial.label, 'seed': trial.seed, **figures}
    atomic_write_json(result_path(trial), record)
    return record
