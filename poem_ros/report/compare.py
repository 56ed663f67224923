"""`poem compare`: methods × datasets × seeds on the same bags, judged by the same evaluation.

Each cell is one `poem fit` and one `poem evaluate` in a child process, so its wall time and peak
memory are its own; the runs stay under OUT/runs/<dataset>/<method>/seed_<s> for inspection.
"""

from __future__ import annotations

import json
import math
import subprocess
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from poem_ros.errors import RunError, UsageError
from poem_ros.report.children import last_error_line, run_module

__all__ = ['compare', 'markdown_table', 'plot_compare', 'run_cell']


def _poem(args: list[str], threads: int) -> subprocess.CompletedProcess[str]:
    """Run the poem CLI in a child process with ``threads`` torch threads."""
    return run_module('poem_ros.cli.main', args, threads)


def run_cell(bag: Path, config: Path, method: str, seed: int, run: Path, iterations: int | None,
             threads: int = 2) -> dict[str, Any]:
    """One fit + evaluation; returns the figures of the cell (or the reason it failed)."""
    fit = ['fit', str(bag), '--config', str(config), '--method', method, '--seed', str(seed),
           '--out', str(run), '--quiet']
    if iterations is not None:
        fit += ['--iterations', str(iterations)]
    t0 = time.perf_counter()
    proc = _poem(fit, threads)
    wall = time.perf_counter() - t0
    if proc.returncode != 0:
        return {'error': last_error_line(proc), 'wall_s': wall}
    summary = json.loads((run / 'summary.json').read_text())
    ev = _poem(['evaluate', str(run), '--json'], threads)
    if ev.returncode != 0:
        return {'error': last_error_line(ev), 'wall_s': wall}
    figures = json.loads(ev.stdout.strip().splitlines()[-1])
    return {**figures, 'wall_s': wall, 'gradient_steps': summary['iterations'],
            'seconds_per_iteration': summary['seconds_per_iteration'], 'peak_mb': summary['peak_rss_mb'],
            'model_size': summary['components'], 'transitions': summary['transitions']}


def _aggregate(cells: list[dict[str, Any]], score: str) -> dict[str, Any]:
    """Mean, spread and range of the score over seeds, mean cost figures."""
    ok = [c for c in cells if 'error' not in c]
    if not ok:
        return {'seeds': 0, 'errors': [c['error'] for c in cells]}
    vals = np.array([c[score] for c in ok], dtype=np.float64)
    out = {'seeds': len(ok), 'mean': float(vals.mean()), 'std': float(vals.std()), 'min': float(vals.min()),
           'max': float(vals.max()), 'values': vals.tolist(),
           **{k: float(np.mean([c.get(k, math.nan) for c in ok])) for k in ok[0] if k.startswith('gym_mean_')},
           'gradient_steps': int(np.mean([c['gradient_steps'] for c in ok])),
           'wall_s': float(np.mean([c['wall_s'] for c in ok])),
           'peak_mb': float(np.max([c['peak_mb'] for c in ok]))}
    if len(ok) < len(cells):
        out['errors'] = [c['error'] for c in cells if 'error' in c]
    return out


def compare(datasets: dict[str, Path], methods: list[str], seeds: list[int], configs: dict[str, Path],
            out: Path, score: str, iterations: int | None = None, threads: int = 2,
            log: Callable[[str], None] = lambda _: None) -> dict[str, Any]:
    """Every method on every dataset for every seed, judged by the system's ``score`` (the key of `poem evaluate`'s
    output); writes OUT/compare.json and returns it.

    ``threads`` is each child's torch/OpenMP thread count: keep children × threads within the cores,
    or the spinning OpenMP threads of an oversubscribed machine inflate wall times tenfold.
    """
    out.mkdir(parents=True, exist_ok=True)
    table: dict[str, dict[str, Any]] = {}
    cells: list[dict[str, Any]] = []
    total, done = len(datasets) * len(methods) * len(seeds), 0
    for dname, bag in datasets.items():
        table[dname] = {}
        for method in methods:
            group = []
            for seed in seeds:
                run = out / 'runs' / dname / method / f'seed_{seed}'
                if run.exists():
                    raise RunError(f'{run} exists already; give compare a fresh --out')
                cell = run_cell(bag, configs[method], method, seed, run, iterations, threads)
                done += 1
                shown = cell.get(score)
                log(f'[{done}/{total}] {dname} {method} seed {seed}: '
                    + (f"{score} {shown:.1f} ({cell['wall_s']:.0f} s)" if shown is not None else cell['error']))
                group.append(cell)
                cells.append({'dataset': dname, 'method': method, 'seed': seed, **cell})
            table[dname][method] = _aggregate(group, score)
    result = {'score': score, 'datasets': {k: str(v) for k, v in datasets.items()}, 'methods': methods,
              'seeds': seeds, 'threads': threads, 'configs': {k: str(v) for k, v in configs.items()}, 'table': table, 'cells': cells}
    (out / 'compare.json').write_text(json.dumps(result, indent=2, default=float))
    return result


def merge(results: list[dict[str, Any]]) -> dict[str, Any]:
    """One result from several compare.json (e.g. methods run side by side on the two cores), re-aggregated from
    their cells; a (dataset, method, seed) cell measured twice is an error."""
    if not results:
        raise UsageError('nothing to merge')
    scores = {r['score'] for r in results}
    if len(scores) != 1:
        raise UsageError(f"cannot merge results judged by different scores: {', '.join(sorted(scores))}")
    score = scores.pop()
    cells, seen = [], set()
    for r in results:
        for c in r['cells']:
            key = (c['dataset'], c['method'], c['seed'])
            if key in seen:
                raise UsageError(f'{key[0]} {key[1]} seed {key[2]} appears in more than one result')
            seen.add(key)
            cells.append(c)
    methods = list(dict.fromkeys(m for r in results for m in r['methods']))
    datasets = {k: v for r in results for k, v in r['datasets'].items()}
    table = {d: {m: _aggregate([c for c in cells if c['dataset'] == d and c['method'] == m], score)
                 for m in methods if any(c['dataset'] == d and c['method'] == m for c in cells)}
             for d in datasets}
    return {'score': score, 'datasets': datasets, 'methods': methods,
            'seeds': sorted({c['seed'] for c in cells}), 'threads': max(r.get('threads', 0) for r in results),
            'configs': {k: v for r in results for k, v in r.get('configs', {}).items()}, 'table': table, 'cells': cells}


def markdown_table(result: dict[str, Any], references: dict[str, float] | None = None) -> str:
    """method × dataset → mean ± std of the score [min … max], the second figure (gymnasium's mean, where the system
    has one), steps, wall time, peak memory; then the given reference scores (e.g. a known optimum)."""
    score = result['score']
    aggs = [agg for row in result['table'].values() for agg in row.values()]
    extra = next((k for agg in aggs for k in agg if k.startswith('gym_mean_')), None)
    head = f' {extra} |' if extra else ''
    lines = [f'| dataset | method | {score} mean ± std | min … max |{head} gradient steps | wall s | peak MB |',
             '|---|---|---|---|' + ('---|' if extra else '') + '---|---|---|']
    for dname, row in result['table'].items():
        for method, agg in row.items():
            if agg['seeds'] == 0:
                lines.append(f"| {dname} | {method} | failed: {agg['errors'][0]} | |" + (' |' if extra else '')
                             + ' | | |')
                continue
            second = f" {agg.get(extra, math.nan):.1f} |" if extra else ''
            lines.append(f"| {dname} | {method} | {agg['mean']:.1f} ± {agg['std']:.1f} (n={agg['seeds']}) | "
                         f"{agg['min']:.1f} … {agg['max']:.1f} |{second} {agg['gradient_steps']} | "
                         f"{agg['wall_s']:.0f} | {agg['peak_mb']:.0f} |")
    lines += [f'\n{label}: {score} {value:.1f} (given, not measured here)' for label, value in (references or {}).items()]
    return '\n'.join(lines) + '\n'


def plot_compare(result: dict[str, Any], path: Path, references: dict[str, float] | None = None) -> Path:
    """Grouped bars of the mean score per dataset and method, every seed as a dot, the given references as dashed
    lines."""
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    datasets, methods = list(result['table']), result['methods']
    width = 0.8 / max(1, len(methods))
    fig, ax = plt.subplots(figsize=(min(14.0, max(6.0, 2.2 + 0.8 * len(datasets) * max(1, len(methods)))), 4.2))
    for m, method in enumerate(methods):
        xs, means = [], []
        for d, dname in enumerate(datasets):
            agg = result['table'][dname].get(method, {'seeds': 0})
            x = d + (m - (len(methods) - 1) / 2) * width
            if agg['seeds']:
                xs.append(x)
                means.append(agg['mean'])
                ax.scatter(np.full(len(agg['values']), x), agg['values'], color='k', s=10, zorder=3)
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
