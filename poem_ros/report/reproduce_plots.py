"""
Figures of `poem reproduce`.

Data distributions, value maps, gradient angles, learning curves.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use('Agg')
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from poem_ros.core.dataset import Transitions  # noqa: E402
from poem_ros.envs.pendulum import wrap_angle  # noqa: E402

__all__ = ['angle_histograms', 'data_distributions', 'learning_curves', 'value_maps']

_LABELS = {'lqr_noisy_linear': ('x₁', 'x₂'), 'pendulum_grid': ('θ (rad)', 'θ̇ (rad/s)'),
           'pendulum_random': ('θ (rad)', 'θ̇ (rad/s)')}


def _save(fig: Any, path: Path) -> Path:
    """Write and close a figure."""
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def data_distributions(sets: dict[str, Transitions], path: Path) -> Path:
    """
    Per dataset: logged states coloured by the action (angles wrapped to ±π).

    And the action histogram.
    """
    fig, axes = plt.subplots(2, len(sets), figsize=(4.6 * len(sets), 7.0), squeeze=False,
                             gridspec_kw={'height_ratios': [3, 1.2]})
    for col, (name, data) in enumerate(sets.items()):
        s, a = data.states.copy(), data.actions[:, 0]
        if name.startswith('pendulum'):
            s[:, 0] = wrap_angle(s[:, 0])
        lim = float(np.max(np.abs(a))) or 1.0
        order = np.random.default_rng(0).permutation(len(a))
        ax = axes[0, col]
        sc = ax.scatter(
            s[order, 0],
            s[order, 1],
            c=a[order],
            cmap='coolwarm',
            vmin=-lim,
            vmax=lim,
            s=3,
            alpha=0.7,
            linewidths=0,
        )
        xl, yl = _LABELS.get(name, ('s₁', 's₂'))
        ax.set(xlabel=xl, ylabel=yl, title=f'{name}: {len(data)} transitions')
        fig.colorbar(sc, ax=ax, label='action (first component)')
        axes[1, col].hist(a, bins=41, color='tab:gray')
        axes[1, col].set(xlabel='action (first component)', ylabel='count')
    return _save(fig, path)


def value_maps(v: dict[str, Any], name: str, path: Path) -> Path:
    """V̂ and the truth side by side on one colour scale, and the error map."""
    states = np.asarray(v['states'])
    xs, ys = np.unique(states[:, 0]), np.unique(states[:, 1])
    shape = (len(xs), len(ys))
    v_hat, v_true = np.asarray(v['v_hat']).reshape(shape), np.asarray(v['v_true']).reshape(shape)
    lo, hi = float(min(v_hat.min(), v_true.min())), float(max(v_hat.max(), v_true.max()))
    fig, axes = plt.subplots(1, 3, figsize=(13.5, 4.0))
    extent = (ys[0], ys[-1], xs[0], xs[-1])
    xl, yl = _LABELS.get(name, ('s₁', 's₂'))
    for ax, img, title in ((axes[0], v_hat, 'POEM V̂'), (axes[1], v_true, 'true V')):
        im = ax.imshow(
            img, origin='lower', extent=extent, aspect='auto', vmin=lo, vmax=hi, cmap='viridis'
        )
        ax.set(title=title, xlabel=yl, ylabel=xl)
        fig.colorbar(im, ax=ax)
    err = v_hat - v_true
    lim = float(np.abs(err).max()) or 1.0
    im = axes[2].imshow(
        err, origin='lower', extent=extent, aspect='auto', cmap='RdBu_r', vmin=-lim, vmax=lim
    )
    axes[2].set(title=f"V̂ − V (relative RMSE {v['relative_rmse']:.3f})", xlabel=yl, ylabel=xl)
    fig.colorbar(im, ax=axes[2])
    fig.suptitle(f'value of the behaviour policy: {name}')
    return _save(fig, path)


def angle_histograms(angles: dict[str, list[float]], path: Path) -> Path:
    """
    Histogram of the angle between POEM's and the true gradient.

    With the median and the 90° line.
    """
    fig, axes = plt.subplots(1, len(angles), figsize=(5.0 * len(angles), 3.8), squeeze=False)
    for ax, (name, vals) in zip(axes[0], angles.items()):
        a = np.asarray(vals)
        ax.hist(a, bins=np.linspace(0, 180, 19), color='tab:blue', alpha=0.8)
        ax.axvline(90.0, color='k', ls=':', lw=1)
        ax.axvline(
            float(np.median(a)), color='tab:red', lw=1.5, label=f'median {np.median(a):.1f}°'
        )
        ax.set(xlabel='angle to the true gradient (degrees)', ylabel='policies',
               title=f'{name}: {np.mean(a < 90):.0%} below 90°, n={a.size}')
        ax.legend(fontsize=8)
    return _save(fig, path)


def learning_curves(curves: dict[str, dict[str, Any]], path: Path) -> Path:
    """
    Return true return (mean and 95 % band over seeds) against iterations.

    Ĵ on a second axis.
    """
    fig, axes = plt.subplots(1, len(curves), figsize=(5.8 * len(curves), 4.0), squeeze=False)
    for ax, (name, c) in zip(axes[0], curves.items()):
        it = np.asarray(c['iterations'])
        ax.plot(it, c['true_mean'], color='tab:green', label=f"true {c['score']}")
        ax.fill_between(
            it,
            c['true_mean'] - c['true_half'],
            c['true_mean'] + c['true_half'],
            color='tab:green',
            alpha=0.25,
        )
        ax.set(
            xlabel='iteration',
            ylabel=f"true {c['score']}",
            title=f"{name}: {len(c['finals'])} seeds",
        )
        twin = ax.twinx()
        jt = np.arange(len(c['j_mean']))
        twin.plot(jt, c['j_mean'], color='tab:purple', lw=1, label='Ĵ (model)')
        twin.fill_between(
            jt,
            c['j_mean'] - c['j_half'],
            c['j_mean'] + c['j_half'],
            color='tab:purple',
            alpha=0.15,
        )
        twin.set_ylabel('Ĵ', color='tab:purple')
        lines = ax.get_legend_handles_labels()[0] + twin.get_legend_handles_labels()[0]
        ax.legend(lines, [ln.get_label() for ln in lines], fontsize=8, loc='lower right')
    return _save(fig, path)
