"""
`poem reproduce`: the thesis's chapter 5 regenerated from the shipped configs.

As PNGs + JSON + Markdown.

Sections (thesis figures): the data distributions (5.2, 5.4, 5.6); value prediction against the
truth — LQR in closed form, the pendulum by rollouts of the same policy — on the LQR behaviour
data, the pendulum grid and the pendulum random-policy data (5.3, 5.5, 5.7); the angle between
POEM's gradient and the true one over drawn policies (5.8, 5.9); learning curves of the true return
with Ĵ alongside, over seeds with datasets regenerated per seed (5.10, 5.11); and the return over
(samples, components) with BIC's choice of k marked. ``quick`` shrinks
every size so the whole report takes a few minutes (the test suite runs it).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
import json
import math
from pathlib import Path
import time
from typing import Any, TYPE_CHECKING

import numpy as np
from poem_ros.core.dataset import Transitions
from poem_ros.envs.generators import generate
from poem_ros.report import reproduce_plots as plots
from poem_ros.report.gradcheck import gradcheck
from poem_ros.report.learning import learning_curve
from poem_ros.report.study import components_study, plot_study
from poem_ros.report.value import value_prediction
from poem_ros.scale.engine import Engine, LocalEngine
from poem_ros.settings import load_setup, packaged_config
import torch

if TYPE_CHECKING:
    from poem_ros.settings import Setup

__all__ = [
    'DATASETS',
    'Sizes',
    'dataset',
    'datasets',
    'learning_curve',
    'report_steps',
    'reproduce',
]


@dataclass(frozen=True)
class Sizes:
    """Every size of the report; ``Sizes.quick()`` is the few-minute version."""

    grid: tuple[int, int, int] = (50, 50, 3)
    random_episodes: int = 80
    random_steps: int = 200
    lqr_episodes: int = 2000
    lqr_steps: int = 20
    pendulum_components: int = 0
    lqr_components: int = 0
    value_grid: int = 11
    value_horizon: int = 300
    lqr_policies: int = 40
    pendulum_policies: int = 100
    rollout_steps: int = 100
    seeds: int = 6
    pendulum_iterations: int = 0
    lqr_iterations: int = 0
    eval_every: int = 25
    ensemble: int = 0
    study_grids: tuple[tuple[int, int, int], ...] = ((20, 20, 3), (35, 35, 3), (50, 50, 3))
    study_components: tuple[int, ...] = (15, 30, 70, 120)

    @staticmethod
    def quick() -> Sizes:
        """Small data, few policies, two seeds, short optimisations."""
        return Sizes(
            grid=(12, 12, 3),
            random_episodes=20,
            random_steps=30,
            lqr_episodes=60,
            lqr_steps=10,
            pendulum_components=8,
            lqr_components=8,
            value_grid=5,
            value_horizon=60,
            lqr_policies=6,
            pendulum_policies=4,
            rollout_steps=30,
            seeds=2,
            pendulum_iterations=12,
            lqr_iterations=12,
            eval_every=4,
            ensemble=1,
            study_grids=((8, 8, 3), (12, 12, 3)),
            study_components=(4, 8),
        )


def _configs(sizes: Sizes) -> dict[str, dict[str, Any]]:
    """
    Return the shipped pendulum and LQR configs with the report's sizes applied.

    Both with POEM's exact gradient (the thesis's method; the shipped pendulum file itself learns
    with averager POEM, whose 200 iterations finish a value-iteration start: the report keeps the
    400 it always ran from scratch).
    """
    pend = load_setup(
        packaged_config('pendulum.yaml'),
        overrides={'method': 'poem', 'optimizer': {'iterations': 400}},
    )
    lqr = load_setup(packaged_config('lqr.yaml'))
    common = {
        'evaluate': {'value_grid': sizes.value_grid, 'value_horizon': sizes.value_horizon},
        'gradcheck': {'rollout_steps': sizes.rollout_steps},
        'guard': {'eval_every': sizes.eval_every},
    }
    pend = pend.override(common)
    lqr = lqr.override(common)
    if sizes.pendulum_components:
        pend = pend.override({'mixture': {'components': [sizes.pendulum_components]}})
    if sizes.lqr_components:
        lqr = lqr.override({'mixture': {'components': [sizes.lqr_components]}})
    if sizes.pendulum_iterations:
        pend = pend.override({'optimizer': {'iterations': sizes.pendulum_iterations}})
    if sizes.lqr_iterations:
        lqr = lqr.override({'optimizer': {'iterations': sizes.lqr_iterations}})
    if sizes.ensemble:
        pend = pend.override({'guard': {'ensemble': sizes.ensemble}})
    return {'pendulum': pend, 'lqr': lqr}


DATASETS = ('lqr_noisy_linear', 'pendulum_grid', 'pendulum_random')
"""The three datasets of chapter 5."""


def dataset(
    cfgs: dict[str, Setup], sizes: Sizes, seed: int, name: str
) -> tuple[Setup, Transitions]:
    """One dataset of chapter 5 (a name of :data:`DATASETS`) with the config it belongs to."""
    pend, lqr = cfgs['pendulum'], cfgs['lqr']
    if name == 'lqr_noisy_linear':
        return lqr, generate(lqr, episodes=sizes.lqr_episodes, steps=sizes.lqr_steps, seed=seed)
    if name == 'pendulum_grid':
        return pend, generate(pend, grid=sizes.grid, seed=seed)
    return pend, generate(
        pend,
        episodes=sizes.random_episodes,
        steps=sizes.random_steps,
        behavior='random',
        seed=seed,
    )


def datasets(
    cfgs: dict[str, Setup], sizes: Sizes, seed: int
) -> dict[str, tuple[Setup, Transitions]]:
    """Return the three datasets of chapter 5, each with the config it belongs to."""
    return {name: dataset(cfgs, sizes, seed, name) for name in DATASETS}


def _band(curves: list[list[float]]) -> tuple[np.ndarray, np.ndarray]:
    """Mean and the half-width of a normal 95 % confidence band over seeds (finite values only)."""
    arr = np.array(curves, dtype=np.float64)
    arr = np.where(np.isfinite(arr), arr, np.nan)
    mean = np.nanmean(arr, axis=0)
    half = 1.96 * np.nanstd(arr, axis=0) / math.sqrt(max(1, arr.shape[0]))
    return mean, half


def _value_section(
    sets: dict[str, tuple[dict[str, Any], Transitions]],
    out: Path,
    summary: dict[str, Any],
    log: Callable[[str], None],
) -> None:
    """V̂ of the behaviour policy against the truth on every dataset, as maps."""
    summary['value'] = {}
    for name, (cfg, data) in sets.items():
        log(f'value prediction: {name} ({len(data)} transitions)')
        v = value_prediction(cfg, data, 0)
        summary['value'][name] = {
            'relative_rmse': v['relative_rmse'],
            'components': v['components'],
        }
        summary['figures'][f'value_{name}'] = str(
            plots.value_maps(v, name, out / f'value_{name}.png')
        )


def _gradient_section(sets: dict[str, tuple[dict[str, Any], Transitions]], sizes: Sizes, out: Path,
                      summary: dict[str, Any], log: Callable[[str], None]) -> None:
    """Angles between POEM's gradient and the truth over drawn LQR and pendulum policies."""
    summary['gradient'] = {}
    angles = {}
    for name, n in (
        ('lqr_noisy_linear', sizes.lqr_policies),
        ('pendulum_grid', sizes.pendulum_policies),
    ):
        cfg, data = sets[name]
        log(f'gradient direction: {name}, {n} policies')
        g = gradcheck(cfg, data, n, 0)
        angles[name] = [r['angle_deg'] for r in g['policies']]
        summary['gradient'][name] = {'median_angle_deg': g['median_angle_deg'],
                                     'fraction_below_90': g['fraction_below_90'],
                                     'constant_median_angle_deg': g['constant_median_angle_deg'],
                                     'policies': len(g['policies'])}
    summary['figures']['gradient'] = str(
        plots.angle_histograms(angles, out / 'gradient_angles.png')
    )


def _curve(cfgs: dict[str, Setup], sizes: Sizes, name: str, seed: int) -> dict[str, Any]:
    """
    One learning curve: the dataset regenerated for the seed, optimised and judged.

    A task for any engine.
    """
    cfg, data = dataset(cfgs, sizes, seed, name)
    return learning_curve(cfg, data, seed, sizes.eval_every)


def _learning_section(cfgs: dict[str, Setup], sizes: Sizes, out: Path, summary: dict[str, Any],
                      log: Callable[[str], None], engine: Engine) -> None:
    """
    Return the true return along the optimisation over seeds, Ĵ alongside.

    The data are regenerated per seed.
    """
    summary['learning'] = {}
    curves_plot = {}
    names = ('lqr_noisy_linear', 'pendulum_grid')
    items = [(cfgs, sizes, name, seed) for name in names for seed in range(sizes.seeds)]
    log(
        f'learning curves: {len(items)} ({", ".join(names)} × {sizes.seeds} seeds) on the'
        f' {engine.name} engine'
    )
    curves = engine.run_all(
        _curve,
        items,
        lambda i, r: log(
            f'learning curve: {items[i][2]}, seed {items[i][3]}: '
            f"{r['score']} {r['final_true']:.4g}"
        ),
    )
    for name in names:
        runs = [c for c, item in zip(curves, items) if item[2] == name]
        mean, half = _band([r['true'] for r in runs])
        jmean, jhalf = _band([r['j_hat'] for r in runs])
        finals = [r['final_true'] for r in runs]
        curves_plot[name] = {
            'iterations': runs[0]['iterations'],
            'true_mean': mean,
            'true_half': half,
            'j_mean': jmean,
            'j_half': jhalf,
            'score': runs[0]['score'],
            'finals': finals,
        }
        summary['learning'][name] = {'score': runs[0]['score'], 'final_true': finals,
                                     'final_mean': float(np.mean(finals)),
                                     'final_j_hat': [r['j_hat'][-1] for r in runs]}
    summary['figures']['learning'] = str(
        plots.learning_curves(curves_plot, out / 'learning_curves.png')
    )


def report_steps(sizes: Sizes) -> int:
    """
    How many messages :func:`reproduce` logs at these sizes.

    One per piece of work: a progress bar's total.
    """
    return 8 + 2 * sizes.seeds + len(sizes.study_grids) * len(sizes.study_components)


def reproduce(out: Path, sizes: Sizes, log: Callable[[str], None] = lambda _: None,
              engine: Engine | None = None) -> dict[str, Any]:
    """
    Write every figure of the report under ``out``; returns (and writes) the summary.

    The learning curves and the study's fits run on ``engine`` (default serially here); the rest is
    quick and runs here.
    """
    engine = engine or LocalEngine()
    out.mkdir(parents=True, exist_ok=True)
    torch.manual_seed(0)
    cfgs = _configs(sizes)
    t_start = time.perf_counter()
    summary: dict[str, Any] = {
        'quick': sizes == Sizes.quick(),
        'sizes': sizes.__dict__,
        'figures': {},
        'engine': engine.name,
    }
    sets = datasets(cfgs, sizes, 0)
    log('data distributions')
    summary['figures']['data'] = str(plots.data_distributions({k: d for k, (_, d) in sets.items()},
                                                              out / 'data_distributions.png'))
    _value_section(sets, out, summary, log)
    _gradient_section(sets, sizes, out, summary, log)
    _learning_section(cfgs, sizes, out, summary, log, engine)
    log('samples x components study')
    study = components_study(
        cfgs['pendulum'], list(sizes.study_grids), list(sizes.study_components), 0, log, engine
    )
    summary['study'] = study
    summary['figures']['study'] = str(plot_study(study, out / 'components_study.png'))
    summary['seconds'] = time.perf_counter() - t_start
    (out / 'summary.json').write_text(json.dumps(summary, indent=2, default=float))
    (out / 'summary.md').write_text(markdown(summary))
    return summary


def markdown(summary: dict[str, Any]) -> str:
    """Return the report's figures and numbers as Markdown."""
    lines = [
        '# POEM, thesis chapter 5 regenerated',
        '',
        f"{'Quick' if summary['quick'] else 'Full'} sizes; {summary['seconds']:.0f} s.",
        '',
        '## Data (Figures 5.2, 5.4, 5.6)',
        '',
        '![data](data_distributions.png)',
        '',
        '## Value prediction (Figures 5.3, 5.5, 5.7)',
        '',
        '| data | k | relative RMSE of V̂ |',
        '|---|---|---|',
    ]
    for name, v in summary['value'].items():
        lines.append(f"| {name} | {v['components']} | {v['relative_rmse']:.3f} |")
    lines += [''] + [f'![value {name}](value_{name}.png)' for name in summary['value']]
    lines += [
        '',
        '## Gradient direction (Figures 5.8, 5.9)',
        '',
        '| data | policies | median angle | fraction < 90° | best constant direction |',
        '|---|---|---|---|---|',
    ]
    for name, g in summary['gradient'].items():
        lines.append(
            f"| {name} | {g['policies']} | {g['median_angle_deg']:.1f}° |"
            f" {g['fraction_below_90']:.2f} | {g['constant_median_angle_deg']:.1f}° |"
        )
    lines += [
        '',
        '![angles](gradient_angles.png)',
        '',
        '## Learning curves (Figures 5.10, 5.11)',
        '',
        '| data | score | final true per seed | mean |',
        '|---|---|---|---|',
    ]
    for name, c in summary['learning'].items():
        finals = ', '.join(f'{v:.3g}' for v in c['final_true'])
        lines.append(f"| {name} | {c['score']} | {finals} | {c['final_mean']:.4g} |")
    st = summary['study']
    lines += [
        '',
        '![learning](learning_curves.png)',
        '',
        '## Choosing k: return over samples × components',
        '',
        '| grid transitions | '
        + ' | '.join(f'k {k}' for k in st['components'])
        + ' | BIC picks |',
        '|---|' + '---|' * (len(st['components']) + 1),
    ]
    for n, row, pick in zip(st['samples'], st['returns'], st['bic_choice']):
        cells = ' | '.join('n/a' if v is None else f'{v:.0f}' for v in row)
        lines.append(f'| {n} | {cells} | {pick if pick is not None else "none"} |')
    lines += ['', '![study](components_study.png)', '']
    return '\n'.join(lines)
