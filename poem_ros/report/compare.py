"""
`poem compare` and `poem sweep`.

Methods × datasets × config variants × seeds on the same bags, judged by the same evaluation.

Each cell is a trial (:mod:`poem_ros.scale.trial`): one `poem fit` and one `poem evaluate` in child
processes, so its wall time and peak memory are its own, run by an engine (serially here, or on
Ray); the runs stay under OUT/runs/<dataset>/<method>[/<variant>]/seed_<s> for inspection.
"""

from __future__ import annotations

from collections.abc import Callable
import math
from pathlib import Path
from typing import Any

import numpy as np
from poem_ros.atomic import atomic_write_json
from poem_ros.errors import RunError, UsageError
from poem_ros.learn.run_dirs import partial_of
from poem_ros.scale.engine import Engine, LocalEngine
from poem_ros.scale.trial import read_result, result_path, Trial
from poem_ros.schema import dump_config
from poem_ros.settings import load_setup

__all__ = ['compare', 'markdown_table', 'merge', 'plan', 'plot_compare', 'NORMALISED']

NORMALISED = ('d4rl_score', 'random_return_here')
"""What `poem evaluate` adds on gymnasium's locomotion tasks, averaged over seeds too."""


def _aggregate(cells: list[dict[str, Any]], score: str) -> dict[str, Any]:
    """Mean, spread and range of the score over seeds, mean cost figures."""
    ok = [c for c in cells if 'error' not in c]
    if not ok:
        return {'seeds': 0, 'errors': [c['error'] for c in cells]}
    vals = np.array([c[score] for c in ok], dtype=np.float64)
    out = {
        'seeds': len(ok),
        'mean': float(vals.mean()),
        'std': float(vals.std()),
        'min': float(vals.min()),
        'max': float(vals.max()),
        'values': vals.tolist(),
        **{
            k: float(np.mean([c.get(k, math.nan) for c in ok]))
            for k in ok[0]
            if k.startswith('gym_mean_') or k in NORMALISED
        },
        'gradient_steps': int(np.mean([c['gradient_steps'] for c in ok])),
        'wall_s': float(np.mean([c['wall_s'] for c in ok])),
        'peak_mb': float(np.max([c['peak_mb'] for c in ok])),
    }
    if len(ok) < len(cells):
        out['errors'] = [c['error'] for c in cells if 'error' in c]
    return out


def _config_files(
    methods: list[str], configs: dict[str, Path], variants: dict[str, dict[str, Any]], out: Path
) -> dict[tuple[str, str], Path]:
    """
    Return the parameter file of every (method, variant).

    The method's own, or it with the variant's overrides written to OUT/configs/ (a key that does
    not exist, or a value out of range, is refused before anything runs).
    """
    files: dict[tuple[str, str], Path] = {}
    for method in methods:
        for variant, tree in variants.items():
            if not variant:
                files[method, variant] = configs[method].resolve()
                continue
            setup = load_setup(configs[method]).override(tree)
            path = out / 'configs' / f'{method}-{variant}.yaml'
            path.parent.mkdir(parents=True, exist_ok=True)
            text = dump_config(setup)
            if path.is_file() and path.read_text() != text:
                raise RunError(
                    f'{path} holds another config than this sweep gives {method}/{variant}; '
                    'resume with the spec it was started with, or give a fresh --out'
                )
            path.write_text(text)
            files[method, variant] = path.resolve()
    return files


def plan(
    datasets: dict[str, Path],
    methods: list[str],
    seeds: list[int],
    configs: dict[str, Path],
    out: Path,
    iterations: int | None = None,
    variants: dict[str, dict[str, Any]] | None = None,
    cache: Path | None = None,
) -> list[Trial]:
    """
    Every trial: datasets × methods × config variants × seeds.

    Each with its run directory under OUT/runs (and ``cache``, the folder its fit keeps the bag's
    transitions in, if any).
    """
    variants = variants or {'': {}}
    files = _config_files(methods, configs, variants, out)
    trials = []
    for dname, bag in datasets.items():
        for method in methods:
            for variant in variants:
                for seed in seeds:
                    label = f'{method}/{variant}' if variant else method
                    trials.append(
                        Trial(
                            dname,
                            str(Path(bag).resolve()),
                            method,
                            variant,
                            seed,
                            str(files[method, variant]),
                            str((out / 'runs' / dname / label / f'seed_{seed}').resolve()),
                            iterations,
                            None if cache is None else str(cache.resolve()),
                        )
                    )
    return trials


def _pending(trials: list[Trial], resume: bool) -> list[Trial]:
    """
    Return the trials still to run: all of them in a fresh OUT.

    With ``resume``, those without a successful record (an interrupted fit resumes from its
    checkpoint, a failed one runs again).
    """
    if not resume:
        for t in trials:
            if Path(t.run).exists() or partial_of(Path(t.run)).exists() or result_path(t).exists():
                raise RunError(
                    f'{t.run} exists already; give a fresh --out (or resume the sweep it'
                    ' belongs to)'
                )
        return list(trials)
    return [t for t in trials if (read_result(t) or {'error': ''}).get('error') is not None]


def compare(
    datasets: dict[str, Path],
    methods: list[str],
    seeds: list[int],
    configs: dict[str, Path],
    out: Path,
    score: str,
    iterations: int | None = None,
    threads: int = 2,
    log: Callable[[str], None] = lambda _: None,
    engine: Engine | None = None,
    variants: dict[str, dict[str, Any]] | None = None,
    resume: bool = False,
    progress: Callable[[int, int, str], None] | None = None,
    cache: Path | None = None,
) -> dict[str, Any]:
    """
    Every method (and config variant) on every dataset for every seed.

    Judged by the system's ``score`` (the key of `poem evaluate`'s output); writes OUT/compare.json
    and returns it.

    The trials run on ``engine`` (default: serially here, each child with ``threads`` torch/OpenMP
    threads; keep children × threads within the cores, or spinning OpenMP threads inflate wall
    times tenfold). ``progress(done, total, figures)`` is told as trials end and while they fit.
    """
    out.mkdir(parents=True, exist_ok=True)
    engine = engine or LocalEngine(threads)
    trials = plan(datasets, methods, seeds, configs, out, iterations, variants, cache)
    todo = _pending(trials, resume)
    total, count = len(trials), {'done': len(trials) - len(todo)}
    if resume and count['done']:
        log(f"resuming: {count['done']} of {total} trials finished already, {len(todo)} to run")
    reported: dict[tuple[str, str, int], dict[str, Any]] = {}

    def done(record: dict[str, Any]) -> None:
        """Keep a finished trial's record and log its line."""
        count['done'] += 1
        reported[record['dataset'], record['method'], record['seed']] = record
        shown = record.get(score)
        log(
            f"[{count['done']}/{total}] {record['dataset']} {record['method']} seed"
            f" {record['seed']}: "
            + (
                f"{score} {shown:.1f} ({record['wall_s']:.0f} s)"
                if shown is not None
                else record['error']
            )
        )
        if progress is not None:
            progress(count['done'], total, '')

    def fitting(trial: Trial, row: dict[str, Any]) -> None:
        """Pass a running trial's latest figures on to ``progress``."""
        if progress is not None:
            j = f" Ĵ {row['j_hat']:.4g}" if 'j_hat' in row else ''
            progress(
                count['done'],
                total,
                f"{trial.dataset} {trial.label} s{trial.seed} it {row.get('iteration')}{j}",
            )

    engine.run_trials(todo, out / 'ray', done, fitting)
    cells = [
        read_result(t)
        or reported.get((t.dataset, t.label, t.seed))
        or {
            'dataset': t.dataset,
            'method': t.label,
            'seed': t.seed,
            'error': 'the trial never ran',
        }
        for t in trials
    ]
    labels = list(dict.fromkeys(t.label for t in trials))
    table = {
        d: {
            m: _aggregate([c for c in cells if c['dataset'] == d and c['method'] == m], score)
            for m in labels
        }
        for d in datasets
    }
    result = {
        'score': score,
        'datasets': {k: str(v) for k, v in datasets.items()},
        'methods': labels,
        'seeds': seeds,
        'threads': threads,
        'engine': engine.name,
        'configs': {k: str(v) for k, v in configs.items()},
        'variants': variants or {},
        'table': table,
        'cells': cells,
    }
    atomic_write_json(out / 'compare.json', result)
    return result


def merge(results: list[dict[str, Any]]) -> dict[str, Any]:
    """
    One result from several compare.json (e.g. methods run side by side on the two cores).

    re-aggregated from their cells; a (dataset, method, seed) cell measured twice is an error, a
    failed one is replaced by its measured re-run.
    """
    if not results:
        raise UsageError('nothing to merge')
    scores = {r['score'] for r in results}
    if len(scores) != 1:
        raise UsageError(
            f"cannot merge results judged by different scores: {', '.join(sorted(scores))}"
        )
    score = scores.pop()
    by_key: dict[tuple[str, str, int], dict[str, Any]] = {}
    for r in results:
        for c in r['cells']:
            key = (c['dataset'], c['method'], c['seed'])
            if key in by_key and 'error' not in by_key[key] and 'error' not in c:
                raise UsageError(
                    f'{key[0]} {key[1]} seed {key[2]} appears in more than one result'
                )
            if key not in by_key or 'error' in by_key[key]:
                by_key[key] = c
    cells = list(by_key.values())
    methods = list(dict.fromkeys(m for r in results for m in r['methods']))
    datasets = {k: v for r in results for k, v in r['datasets'].items()}
    table = {d: {m: _aggregate([c for c in cells if c['dataset'] == d and c['method'] == m], score)
                 for m in methods if any(c['dataset'] == d and c['method'] == m for c in cells)}
             for d in datasets}
    return {
        'score': score,
        'datasets': datasets,
        'methods': methods,
        'seeds': sorted({c['seed'] for c in cells}),
        'threads': max(r.get('threads', 0) for r in results),
        'configs': {k: v for r in results for k, v in r.get('configs', {}).items()},
        'table': table,
        'cells': cells,
    }


def markdown_table(result: dict[str, Any], references: dict[str, float] | None = None) -> str:
    """
    Return method × dataset → mean ± std of the score [min … max].

    The second figure (gymnasium's mean, where the system has one), steps, wall time, peak memory;
    then the given reference scores (e.g. a known optimum).
    """
    score = result['score']
    aggs = [agg for row in result['table'].values() for agg in row.values()]
    extra = next(
        (k for agg in aggs for k in agg if k.startswith('gym_mean_') and k != score), None
    )
    head = f' {extra} |' if extra else ''
    lines = [
        (
            f'| dataset | method | {score} mean ± std | min … max |{head} gradient steps | wall s'
            ' | peak MB |'
        ),
        '|---|---|---|---|' + ('---|' if extra else '') + '---|---|---|',
    ]
    for dname, row in result['table'].items():
        for method, agg in row.items():
            if agg['seeds'] == 0:
                lines.append(
                    f"| {dname} | {method} | failed: {agg['errors'][0]} | |"
                    + (' |' if extra else '')
                    + ' | | |'
                )
                continue
            second = f' {agg.get(extra, math.nan):.1f} |' if extra else ''
            lines.append(
                f"| {dname} | {method} | {agg['mean']:.1f} ± {agg['std']:.1f} (n={agg['seeds']}) |"
                f" {agg['min']:.1f} … {agg['max']:.1f} |{second} {agg['gradient_steps']} |"
                f" {agg['wall_s']:.0f} | {agg['peak_mb']:.0f} |"
            )
    lines += [
        f'\n{label}: {score} {value:.1f} (given, not measured here)'
        for label, value in (references or {}).items()
    ]
    if any('d4rl_score' in agg for agg in aggs):
        lines += ['', *normalised_table(result)]
    return '\n'.join(lines) + '\n'


def normalised_table(result: dict[str, Any]) -> list[str]:
    """
    Return D4RL's normalised score of every row, and the same against references measured here.

    Here: 0 the uniform random policy on the same starts, 100 the best row of the dataset.
    """
    lines = [
        '| dataset | method | D4RL score | score here | random here (= 0) | best row (= 100) |',
        '|---|---|---|---|---|---|',
    ]
    for dname, row in result['table'].items():
        done = {m: agg for m, agg in row.items() if agg['seeds'] and 'd4rl_score' in agg}
        if not done:
            continue
        best = max(agg['mean'] for agg in done.values())
        for method, agg in done.items():
            low = agg['random_return_here']
            here = 100.0 * (agg['mean'] - low) / (best - low) if best > low else math.nan
            lines.append(f"| {dname} | {method} | {agg['d4rl_score']:.1f} | {here:.1f}"
                         f' | {low:.1f} | {best:.1f} |')
    return lines


def plot_compare(
    result: dict[str, Any], path: Path, references: dict[str, float] | None = None
) -> Path:
    """
    Plot grouped bars of the mean score per dataset and method, every seed as a dot.

    The given references as dashed lines.
    """
    import matplotlib  # heavy; loaded only where a figure is drawn
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt  # after matplotlib.use: the headless backend
    datasets, methods = list(result['table']), result['methods']
    width = 0.8 / max(1, len(methods))
    fig, ax = plt.subplots(
        figsize=(min(14.0, max(6.0, 2.2 + 0.8 * len(datasets) * max(1, len(methods)))), 4.2)
    )
    for m, method in enumerate(methods):
        xs, means = [], []
        for d, dname in enumerate(datasets):
            agg = result['table'][dname].get(method, {'seeds': 0})
            x = d + (m - (len(methods) - 1) / 2) * width
            if agg['seeds']:
                xs.append(x)
                means.append(agg['mean'])
                ax.scatter(
                    np.full(len(agg['values']), x), agg['values'], color='k', s=10, zorder=3
                )
        ax.bar(xs, means, width=width * 0.95, label=method)
    ax.set_xticks(range(len(datasets)), datasets)
    ax.set_ylabel(result['score'] + ' (higher is better)')
    ax.set_title('same data, judged on the true system', fontsize=10)
    ax.axhline(0.0, color='0.5', lw=0.5)
    for label, value in (references or {}).items():
        ax.axhline(value, color='k', ls='--', lw=0.8, label=f'{label} {value:g}')
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
