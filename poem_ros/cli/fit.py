"""`poem fit`: read bags, fit the method and write a run directory with a deployable actor."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from poem_ros.cli.common import add_cache_option, load_config, read_bags
from poem_ros.cli.fit_overrides import fit_overrides
from poem_ros.cli.options import ITERATIONS, SEED, THREADS
from poem_ros.cli.progress import Progress
from poem_ros.learn.settings import METHODS

HELP = 'fit POEM to bags and write a run directory with a deployable actor'
DESCRIPTION = (
    'Read the bags, fit the mixture, optimise the policy on the model only and write'
    ' RUN/{config.yaml, mixture.npz, actor.pt2, actor.state.pt, actor.onnx (the same actor'
    ' with its deployment contract), gate_states.npz, support.npz, metrics.jsonl,'
    ' summary.json} (NOPG: kernels.npz for mixture.npz; averager: averager.npz; a d3rlpy'
    ' baseline: d3rlpy.d3, and an actor.state.pt that d3rlpy rebuilds its greedy policy'
    ' from). An interrupted POEM or NOPG fit resumes from RUN.partial.'
)


def add_arguments(p: argparse.ArgumentParser) -> None:
    """Add the bags, --out, the method and the fit's overrides."""
    p.add_argument(
        'bags', nargs='+', type=Path, help='rosbag2 bag directories (or .mcap/.db3 files)'
    )
    p.add_argument('--config', type=Path)
    p.add_argument('--out', type=Path, required=True, help='run directory to create')
    add_cache_option(p)
    p.add_argument(
        '--method',
        choices=list(METHODS),
        help=(
            "poem: the mixture and its exact gradient (default: the config's method); averager:"
            ' averager POEM (local linear dynamics, a value basis on logged-state centres with an'
            ' unknown state, value iteration, then the exact gradient; every choice from the data,'
            " printed); nopg: NOPG's n x n kernel model; semi: the mixture critic with the"
            ' semi-gradient; rollout: policy search through rollouts of the local linear dynamics'
            ' inside the data, from an LQR on the learned model (robots with many joints; config/'
            "robot.yaml); td3bc, iql, cql, bc: d3rlpy's algorithms with their defaults for"
            ' baselines.steps gradient steps (needs pip install "poem_ros[baselines]")'
        ),
    )
    p.add_argument(
        '--seed', type=SEED, default=0, help='drives mixture init, policy init and resampling'
    )
    p.add_argument(
        '--components',
        help=(
            'override mixture.components: N; a comma list to choose from by BIC; auto '
            '(BIC over 25,50,100,200); dp (a Dirichlet-process mixture truncated at '
            '200 decides k)'
        ),
    )
    p.add_argument(
        '--iterations',
        type=ITERATIONS,
        help='override optimizer.iterations (for a d3rlpy baseline: baselines.steps, its gradient'
        ' steps)',
    )
    p.add_argument(
        '--threads', type=THREADS, default=2, help='torch threads of the fit (default 2)'
    )
    p.add_argument(
        '--restart',
        action='store_true',
        help=(
            'discard the checkpoint an unfinished fit of another config, data or seed left in'
            ' OUT.partial (without it such a fit is refused: resuming it would mix the two)'
        ),
    )
    p.add_argument(
        '--judge',
        action='store_true',
        help=(
            'where a simulator exists (system.name mujoco, pendulum, lqr, the gym tasks): score'
            ' every actor the fit considers (the LQR starts, iterates, the actor kept) by Ĵ and'
            " by the true return on `poem evaluate`'s starts, and print how well Ĵ ranks them"
            " (Spearman); kept in summary.json's judge. The fit itself never sees these numbers"
        ),
    )
    p.add_argument(
        '--quiet',
        action='store_true',
        help=(
            'no progress bar and no choice lines (a bar on a terminal, a '
            'progress line every 10 s otherwise)'
        ),
    )


def main(a: argparse.Namespace) -> int:
    """Fit the bags into --out with a progress bar, then print the run's figures in one line."""
    # torch: loaded when a fit runs, so `poem --help` and `poem config show` start at once
    from poem_ros.learn.estimators import j_hat_label
    from poem_ros.learn.run import fit_data, progress_figures, refuse_existing
    cfg = fit_overrides(load_config(a.config), a.method, a.components, a.iterations)
    baseline = cfg.offline_rl
    j_name = j_hat_label(cfg.method)
    bar = Progress(
        cfg.gradient_steps, f'poem fit ({cfg.method})', 'step' if baseline else 'it', quiet=a.quiet
    )

    def progress(row: dict[str, Any]) -> None:
        if baseline:
            bar.update(
                row['iteration'],
                ' '.join(f'{k} {v:.3g}' for k, v in progress_figures(row).items()),
            )
        else:
            bar.update(
                row['iteration'] + 1, f"{j_name} {row['j_hat']:.4g} |∇| {row['grad_norm']:.3g}"
            )

    try:
        refuse_existing(a.out)
        data = read_bags(a.bags, cfg, a.quiet, a.cache)
        summary = fit_data(cfg, data, a.bags, a.out, a.seed, bar.write, progress,
                           restart=a.restart, threads=a.threads, judge=a.judge)
    finally:
        bar.close()
    print(_summary_line(a.out, cfg.method, j_name, baseline, summary))
    return 0


def _summary_line(out: Path, method: str, j_name: str, baseline: bool,
                  summary: dict[str, Any]) -> str:
    """Return the line `poem fit` ends with: the run, its figures and its chosen checkpoint."""
    if baseline:
        return (
            f"wrote {out}: {method} (d3rlpy {summary['d3rlpy']}), {summary['iterations']}"
            f" gradient steps ({summary['seconds_per_iteration']:.3g} s each),"
            f" {summary['model_size']} parameters"
        )
    return (
        f"wrote {out}: {j_name} {summary['j_hat']:.6g} (the model's estimate of the γ"
        f" {summary['gamma']:g}-discounted return), k {summary['model_size']}, "
        f"{summary['iterations']} iterations ({summary['seconds_per_iteration']:.3g} s each), "
        f"checkpoint of iteration {summary['selected_iteration']} ({summary['selected_by']})"
    )
