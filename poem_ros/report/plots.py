"""Figures of a run: the deployed actor from hanging down, and Ĵ over the optimisation."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any, TYPE_CHECKING

import matplotlib

matplotlib.use('Agg')
import matplotlib.pyplot as plt  # noqa: E402
from poem_ros.envs.systems import make_system  # noqa: E402
from poem_ros.report.evaluation import load_actor, numpy_policy  # noqa: E402

if TYPE_CHECKING:
    from poem_ros.envs.settings import ReadsSystemSections

__all__ = ['plot_run', 'read_metrics']


def read_metrics(run: Path) -> list[dict[str, Any]]:
    """Rows of RUN/metrics.jsonl."""
    path = Path(run) / 'metrics.jsonl'
    return (
        [json.loads(line) for line in path.read_text().splitlines() if line.strip()]
        if path.is_file()
        else []
    )


def plot_run(run: Path, setup: ReadsSystemSections, figures: dict[str, Any] | None = None) -> Path:
    """
    RUN/evaluation.png: Ĵ per iteration.

    And where the system has a showcase rollout (the pendulum from hanging down) its angle and
    action over time.
    """
    run = Path(run)
    rows = read_metrics(run)
    show = make_system(setup).showcase(numpy_policy(load_actor(run)))
    fig, axes = plt.subplots(1, 3 if show else 1, figsize=(15 if show else 6, 4), squeeze=False)
    ax = axes[0, 0]
    it = [r['iteration'] for r in rows if r.get('j_hat') is not None and not r.get('rejected')]
    j = [r['j_hat'] for r in rows if r.get('j_hat') is not None and not r.get('rejected')]
    ax.plot(it, j, lw=1.5, label='Ĵ (model)')
    held = [(r['iteration'], r['j_holdout']) for r in rows if 'j_holdout' in r]
    if held:
        ax.plot(*zip(*held), 'o-', ms=3, label='Ĵ held-out')
    ax.set(xlabel='iteration', ylabel='Ĵ', title='objective during `poem fit`')
    ax.legend()
    ax.grid(alpha=0.3)
    if show:
        t = show['time']
        axes[0, 1].plot(t, show['angle'], lw=1.5)
        axes[0, 1].axhline(0.0, color='k', lw=0.5)
        axes[0, 1].set(xlabel='time [s]', ylabel='θ [rad] (0 = upright)', title=show['title'])
        axes[0, 2].plot(t[:-1], show['action'], lw=1.0)
        axes[0, 2].set(xlabel='time [s]', ylabel='torque u [N·m]', title='actor.pt2 commands')
        for a in axes[0, 1:]:
            a.grid(alpha=0.3)
    if figures:
        fig.suptitle(
            ', '.join(f'{k} {v:.4g}' for k, v in figures.items() if isinstance(v, float)),
            fontsize=9,
        )
    fig.tight_layout()
    out = run / 'evaluation.png'
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out
