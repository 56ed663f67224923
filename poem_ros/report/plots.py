"""Figures of a run: the deployed actor from hanging down, and Ĵ over the optimisation."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use('Agg')
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from poem_ros.envs.pendulum import PendulumParams, rollout, wrap_angle  # noqa: E402
from poem_ros.report.evaluation import load_actor, numpy_policy  # noqa: E402

__all__ = ['plot_run', 'read_metrics']


def read_metrics(run: Path) -> list[dict[str, Any]]:
    """Rows of RUN/metrics.jsonl."""
    path = Path(run) / 'metrics.jsonl'
    return [json.loads(line) for line in path.read_text().splitlines() if line.strip()] if path.is_file() else []


def plot_run(run: Path, cfg: dict[str, Any], figures: dict[str, Any] | None = None) -> Path:
    """RUN/evaluation.png: Ĵ per iteration, and for the pendulum θ(t), u(t) from hanging down."""
    run = Path(run)
    rows = read_metrics(run)
    pendulum = cfg['system']['name'] == 'pendulum'
    fig, axes = plt.subplots(1, 3 if pendulum else 1, figsize=(15 if pendulum else 6, 4), squeeze=False)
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
    if pendulum:
        params = PendulumParams.from_config(cfg)
        steps = cfg['evaluate']['steps']
        tr = rollout(params, numpy_policy(load_actor(run)), np.array([[np.pi, 0.0]]), steps)
        t = np.arange(steps + 1) * params.dt
        ret = float(tr['rewards'].sum())
        axes[0, 1].plot(t, wrap_angle(tr['states'][0, :, 0]), lw=1.5)
        axes[0, 1].axhline(0.0, color='k', lw=0.5)
        axes[0, 1].set(xlabel='time [s]', ylabel='θ [rad] (0 = upright)',
                       title=f'from hanging down: return {ret:.1f} over {steps} steps')
        axes[0, 2].plot(t[:-1], tr['actions'][0, :, 0], lw=1.0)
        axes[0, 2].set(xlabel='time [s]', ylabel='torque u [N·m]', title='actor.pt2 commands')
        for a in axes[0, 1:]:
            a.grid(alpha=0.3)
    if figures:
        fig.suptitle(', '.join(f'{k} {v:.4g}' for k, v in figures.items() if isinstance(v, float)), fontsize=9)
    fig.tight_layout()
    out = run / 'evaluation.png'
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out
