"""
`poem compare`: methods × datasets × seeds on the same bags, judged on the true system.

Also what `poem sweep` shares with it: the engine and its progress bar, --reference and the
table, plot and JSON written at the end.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

from poem_ros.cli.common import load_config
from poem_ros.cli.options import engine_options, ITERATIONS, SEEDS
from poem_ros.cli.progress import Progress
from poem_ros.errors import UsageError
from poem_ros.learn.settings import METHODS
from poem_ros.report.compare_inputs import dataset_names, read_compare_result, suite_bags
from poem_ros.scale.sweep import common_score
from poem_ros.settings import packaged_config

HELP = 'methods x datasets x seeds on the same bags, judged on the true system'
DESCRIPTION = (
    'Fit every method to every dataset for every seed (each a `poem fit` + '
    '`poem evaluate` in a child process) and print, write and plot the table: '
    'return (pendulum hanging_down_500, mean over seeds), gradient steps, wall '
    'time, peak memory. Runs stay under OUT/runs for inspection.'
)


def add_arguments(p: argparse.ArgumentParser) -> None:
    """Add the datasets, methods, seeds, the engine's options, references and --out."""
    p.add_argument(
        '--config', type=Path, help='parameter file for every method without its own'
    )
    p.add_argument(
        '--config-for',
        action='append',
        default=[],
        metavar='METHOD=FILE',
        help="a method's own parameter file, e.g. nopg=config/pendulum_nopg.yaml (repeatable)",
    )
    p.add_argument('--data', type=Path, nargs='+', help='one bag per dataset')
    p.add_argument(
        '--suite',
        type=Path,
        metavar='DIR',
        help='every bag in DIR as a dataset (what poem generate --suite wrote), besides --data',
    )
    p.add_argument(
        '--merge',
        type=Path,
        nargs='+',
        metavar='DIR',
        help=(
            'instead of fitting: merge the compare.json of earlier compares (e.g. methods run side'
            ' by side) into one table and plot in --out'
        ),
    )
    p.add_argument(
        '--methods', default='averager,poem,nopg,semi', help=f"comma list of {', '.join(METHODS)}"
    )
    p.add_argument('--seeds', type=SEEDS, default=3, help='seeds 0 … N-1 per cell (default 3)')
    p.add_argument(
        '--iterations',
        type=ITERATIONS,
        help=(
            "override what every method counts: optimizer.iterations, or a d3rlpy baseline's"
            ' baselines.steps'
        ),
    )
    engine_options(
        p,
        'local: torch threads of each fit (default 2; use 1 while other jobs share the cores)',
    )
    p.add_argument(
        '--reference',
        action='append',
        default=[],
        metavar='LABEL=SCORE',
        help=(
            "a known score drawn as a dashed line and listed under the table, e.g. 'DP"
            " oracle=-301' (repeatable; given, not measured)"
        ),
    )
    p.add_argument(
        '--out', type=Path, required=True, help='directory for runs, compare.json/.md/.png'
    )
    p.add_argument('--json', action='store_true')


def main(a: argparse.Namespace) -> int:
    """Merge earlier results, or fit and judge every cell; then print and write the table."""
    references(a.reference)  # refused before anything runs
    if a.merge:
        return _merge(a)
    if a.suite is not None:
        a.data = list(a.data or []) + suite_bags(a.suite)
    if not a.data:
        raise UsageError('poem compare needs --data BAG... or --suite DIR (or --merge DIR...)')
    methods = [m.strip() for m in a.methods.split(',') if m.strip()]
    unknown = [m for m in methods if m not in METHODS]
    if unknown:
        raise UsageError(
            f"unknown method(s) {', '.join(unknown)}; poem compare runs {', '.join(METHODS)}"
        )
    configs = _configs(a, methods)
    for m in methods:
        load_config(configs[m])
    score = common_score(methods, configs)
    datasets = dataset_names(a.data)
    result = run_compare(
        a, datasets, methods, list(range(a.seeds)), configs, score, a.iterations, None, False
    )
    return report_compare(result, a)


def _merge(a: argparse.Namespace) -> int:
    """Join the compare.json of earlier compares into one table and plot in --out."""
    if a.data:
        raise UsageError(
            'give either --data (fit and judge) or --merge (combine earlier results), not both'
        )
    # torch: loaded when the verb runs, so `poem --help` starts at once
    from poem_ros.report.compare import merge
    results = []
    for d in a.merge:
        path = d / 'compare.json' if d.is_dir() else d
        if not path.is_file():
            raise UsageError(f'no compare.json in {d}')
        results.append(read_compare_result(path))
    result = merge(results)
    a.out.mkdir(parents=True, exist_ok=True)
    (a.out / 'compare.json').write_text(json.dumps(result, indent=2, default=float))
    return report_compare(result, a)


def _configs(a: argparse.Namespace, methods: list[str]) -> dict[str, Path]:
    """Return each method's parameter file: its --config-for, else --config, else the shipped."""
    own = {}
    for item in a.config_for:
        method, sep, file = item.partition('=')
        if not sep or method not in METHODS:
            raise UsageError(
                f'--config-for takes METHOD=FILE with METHOD one of {", ".join(METHODS)}, got'
                f' {item!r}'
            )
        own[method] = Path(file)
    default = a.config if a.config is not None else packaged_config('pendulum.yaml')
    return {m: own.get(m, default) for m in methods}


def run_compare(
    a: argparse.Namespace,
    datasets: dict[str, Path],
    methods: list[str],
    seeds: list[int],
    configs: dict[str, Path],
    score: str,
    iterations: int | None,
    variants: dict[str, dict[str, Any]] | None,
    resume: bool,
) -> dict[str, Any]:
    """compare() on the engine the options name (Ray joined or started here), with a bar."""
    # torch: loaded when the verb runs, so `poem --help` starts at once
    from poem_ros.report.compare import compare
    from poem_ros.scale.engine import make_engine
    total = len(datasets) * len(methods) * len(seeds) * len(variants or {'': {}})
    bar = Progress(total, f'poem {a.command}', 'trial', quiet=a.quiet or a.json)
    try:
        return compare(
            datasets,
            methods,
            seeds,
            configs,
            a.out,
            score,
            iterations,
            a.threads,
            bar.write,
            make_engine(a.engine, a.address, a.cpus_per_trial, a.threads, bar.write),
            variants,
            resume,
            lambda done, _, figures: bar.update(done, figures),
            trial_cache(a),
        )
    finally:
        bar.close()


def trial_cache(a: argparse.Namespace) -> Path | None:
    """Return the folder the trials keep the bags' transitions in: --cache, OUT/bag-cache, none."""
    if a.cache is None:
        return a.out / 'bag-cache'
    return None if str(a.cache) == 'none' else a.cache


def references(items: list[str]) -> dict[str, float]:
    """Return --reference LABEL=SCORE items as a dict; a malformed one is a usage error."""
    out: dict[str, float] = {}
    for item in items:
        label, _, value = item.rpartition('=')
        try:
            score = float(value)
        except ValueError:
            label = ''
        if not label.strip():
            raise UsageError(f'--reference takes LABEL=SCORE, e.g. "DP oracle=-301", got {item!r}')
        out[label.strip()] = score
    return out


def report_compare(result: dict[str, Any], a: argparse.Namespace) -> int:
    """Write OUT/compare.md and compare.png and print the table (or its JSON)."""
    # matplotlib: loaded when a table is written, so `poem --help` starts at once
    from poem_ros.report.compare import markdown_table, plot_compare
    refs = references(a.reference)
    table = markdown_table(result, refs)
    (a.out / 'compare.md').write_text(table)
    plot = plot_compare(result, a.out / 'compare.png', refs)
    if a.json:
        print(json.dumps(result['table'], default=float))
    else:
        print(table, end='')
        print(f'wrote {a.out / "compare.json"}, {a.out / "compare.md"}, {plot}')
    return 0
