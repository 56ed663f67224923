"""`poem evaluate`: judge a run's actor on the true system."""

from __future__ import annotations

import argparse
from pathlib import Path

from poem_ros.cli.common import emit, load_config

HELP = "judge a run's actor.pt2 on the true system"
DESCRIPTION = (
    'pendulum: {"hanging_down_500", "gym_mean_200"}; lqr: {"J_true", "J_hat", ...};'
    ' mujoco: {"gym_mean_N": the mean return of evaluate.gym_episodes episodes of'
    ' evaluate.gym_steps steps, "returns", "mean_length"; the gymnasium locomotion tasks'
    ' half-cheetah, hopper and walker2d add "d4rl_score" (100 · (R − R_random) / (R_expert −'
    ' R_random), D4RL\'s constants "d4rl_random", "d4rl_expert") and "random_return_here" (a'
    ' uniform random policy on the same starts)}; robot: no ground truth (exit 2). MuJoCo'
    " tasks but gymnasium's judge on evaluate.gym_episodes starts drawn uniformly"
    ' (numpy default_rng(0)) from data.initial_low/high, else qpos0 ± 0.1 and velocities ± 0.1,'
    ' the same for every actor and reference; each step pays the reward of the state it reaches'
    ' and the command that reached it, undiscounted (docs/robots.md, "Judging an actor").'
    " J_hat (j_hat) is the learned model's estimate of the gamma-discounted return from the"
    " fit's starts, as j_hat_is says: not the true return; MuJoCo's discounted_return is the"
    ' true discounted return of the judged episodes (the same gamma).'
)


def add_arguments(p: argparse.ArgumentParser) -> None:
    """Add the run, --config, --json and --plot."""
    p.add_argument('run', type=Path)
    p.add_argument('--config', type=Path, help='default: RUN/config.yaml')
    p.add_argument('--json', action='store_true')
    p.add_argument(
        '--references',
        action='store_true',
        help=(
            'MuJoCo models with system.task quadratic: also judge zero torque, the expert (the'
            " task's LQR) and the best LQR of R x {1, 10, 100}, linearised on the true physics at"
            ' system.reward_target, on the same starts; adds "references" {zero, expert, lqr,'
            ' lqr_r_scale} and "cost_ratio_lqr" (the actor\'s return over the LQR\'s: 1 is the'
            " LQR's cost)"
        ),
    )
    p.add_argument(
        '--plot',
        action='store_true',
        help='also write RUN/evaluation.png (Ĵ curve, rollout from hanging down)',
    )


def main(a: argparse.Namespace) -> int:
    """Print the run's figures on the true system (and write its plot)."""
    # torch: loaded when the verb runs, so `poem --help` starts at once
    from poem_ros.learn.run import limit_threads
    from poem_ros.report.evaluation import evaluate_run
    from poem_ros.report.plots import plot_run
    from poem_ros.report.references import with_references
    limit_threads()
    cfg = load_config(a.config if a.config is not None else a.run / 'config.yaml')
    figures = evaluate_run(a.run, cfg)
    if a.references:
        figures = with_references(figures, cfg)
    if a.plot:
        figures['plot'] = str(plot_run(a.run, cfg, figures))
    emit(figures, a.json)
    return 0
