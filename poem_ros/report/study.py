"""
Return against (samples, components): does the k that BIC picks learn the best policy?.

For each grid size and each k the pendulum is learned as `poem fit` would (the true system only
judges the result), and BIC over the same list of k is computed on the same data, so the heat map
shows both the return and where `--components auto` would land.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import replace
from pathlib import Path
from typing import Any, TYPE_CHECKING

import numpy as np
from poem_ros.core.model import fit_model
from poem_ros.envs.generators import generate
from poem_ros.envs.systems import make_system
from poem_ros.errors import MixtureError
from poem_ros.report.learning import learning_curve
from poem_ros.scale.engine import Engine, LocalEngine

if TYPE_CHECKING:
    from poem_ros.core.dataset import Transitions
    from poem_ros.learn.sections import ReadsModelSections
    from poem_ros.settings import Setup

__all__ = ['components_study', 'plot_study']


def _bic_choice(setup: ReadsModelSections, data: Any, ks: list[int],
                seed: int) -> tuple[int, dict[int, float]]:
    """Return the k BIC picks from the ``ks`` the data supports, with every score."""
    system = make_system(setup)
    model, scores = fit_model(
        data,
        system.state_map(setup.mixture.representation),
        setup.gamma,
        replace(setup.mixture, components=tuple(ks)),
        system.action_low,
        system.action_high,
        seed,
        setup.qvalue,
    )
    return model.k, scores


def _study_cell(cfg: Setup, data: Transitions, k: int, seed: int) -> float | str:
    """
    Return the final true return of k components on a grid's data.

    Or why the data cannot support k (a task for any engine).
    """
    try:
        run = learning_curve(
            cfg.override({'mixture': {'components': [k]}}), data, seed, cfg.optimizer.iterations
        )
    except MixtureError as exc:
        return str(exc)
    return float(run['final_true'])


def components_study(
    cfg: Setup,
    grids: list[tuple[int, int, int]],
    ks: list[int],
    seed: int,
    log: Callable[[str], None] = lambda _: None,
    engine: Engine | None = None,
) -> dict[str, Any]:
    """
    Return final true return for every (grid, k) (None where the data cannot support k).

    BIC's choice per grid; the fits run on ``engine`` (default serially here).
    """
    engine = engine or LocalEngine()
    chosen: list[int | None] = []
    sets = [generate(cfg, grid=grid, seed=seed) for grid in grids]
    for data in sets:
        try:
            chosen.append(_bic_choice(cfg, data, ks, seed)[0])
        except MixtureError:
            chosen.append(None)
    items = [(cfg, data, k, seed) for data in sets for k in ks]
    score = make_system(cfg).score()

    def said(i: int, value: float | str) -> None:
        """Log one cell of the study: its samples, k and figure."""
        n, k = len(items[i][1]), items[i][2]
        log(
            f'study: {n} samples, k {k}: '
            + (value if isinstance(value, str) else f'{score} {value:.1f}')
        )

    values = engine.run_all(_study_cell, items, said)
    returns = np.array(
        [np.nan if isinstance(v, str) else v for v in values], dtype=np.float64
    ).reshape(len(grids), len(ks))
    return {
        'samples': [int(np.prod(g)) for g in grids],
        'grids': [list(g) for g in grids],
        'components': ks,
        'returns': [[None if np.isnan(v) else float(v) for v in row] for row in returns],
        'bic_choice': chosen,
        'seed': seed,
    }


def plot_study(study: dict[str, Any], path: Path) -> Path:
    """Heat map of the return over samples × components, BIC's pick outlined per row."""
    import matplotlib  # heavy; loaded only where a figure is drawn
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt  # after matplotlib.use: the headless backend

    vals = np.array(
        [[np.nan if v is None else v for v in row] for row in study['returns']], dtype=float
    )
    fig, ax = plt.subplots(
        figsize=(1.4 + 1.1 * len(study['components']), 1.4 + 0.8 * len(study['samples']))
    )
    im = ax.imshow(vals, cmap='viridis', aspect='auto', origin='lower')
    for (i, j), v in np.ndenumerate(vals):
        ax.text(j, i, 'n/a' if np.isnan(v) else f'{v:.0f}', ha='center', va='center', fontsize=8,
                color='w' if np.isnan(v) or v < np.nanmedian(vals) else 'k')
    for i, k in enumerate(study['bic_choice']):
        if k in study['components']:
            j = study['components'].index(k)
            ax.add_patch(plt.Rectangle((j - 0.5, i - 0.5), 1, 1, fill=False, ec='tab:red', lw=2))
    ax.set_xticks(range(len(study['components'])), [str(k) for k in study['components']])
    ax.set_yticks(range(len(study['samples'])), [str(n) for n in study['samples']])
    ax.set(xlabel='mixture components k', ylabel='grid transitions',
           title="hanging-down return (red: BIC's k)")
    fig.colorbar(im, ax=ax)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
