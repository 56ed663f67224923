"""
The arm suite: robots with 2, 3 and 7 joints learned from random, demonstrated and mixed logs.

Each arm is a shipped MuJoCo model with the quadratic task; its learning sections are those of
config/robot.yaml, unchanged, and only ``system``, ``data``, ``behavior``, ``initial_state`` and
``evaluate`` are the arm's. References on the same starts: zero action, the noise-free expert
(the task's LQR on the true physics) and the best LQR of R × {1, 10, 100}.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
import json
from pathlib import Path
import resource
import time
from typing import Any

import numpy as np
from poem_ros.baselines.settings import OFFLINE_RL
from poem_ros.envs.generators import generate
from poem_ros.envs.systems import make_system
from poem_ros.errors import UsageError
from poem_ros.learn.run import fit_run
from poem_ros.learn.settings import METHODS
from poem_ros.report.evaluation import evaluate_run
from poem_ros.report.references import references
from poem_ros.settings import load_setup, packaged_config, Setup, setup_from_tree

__all__ = ['ARMS', 'DATA_KINDS', 'is_config', 'arm_name', 'arm_setup', 'widened', 'bench_arms',
           'arms_table', 'check_choices']

ARMS: dict[str, dict[str, Any]] = {
    'reacher': {
        'system': {'name': 'mujoco', 'task': 'quadratic', 'model': 'reacher_arm', 'frame_skip': 2,
                   'dt': 0.02, 'episode_steps': 50, 'reward_target': [1.0, 0.5, 0.0, 0.0]},
        'data': {'episodes': 40, 'steps': 50},
        'evaluate': {'gym_episodes': 20, 'gym_steps': 50},
    },
    'arm3': {
        'system': {'name': 'mujoco', 'task': 'quadratic', 'model': 'arm3_gravity',
                   'frame_skip': 2, 'dt': 0.02, 'episode_steps': 100,
                   'reward_target': [0.3, -0.4, 0.2, 0.0, 0.0, 0.0]},
        'data': {'episodes': 40, 'steps': 100},
        'evaluate': {'gym_episodes': 20, 'gym_steps': 100},
    },
    'arm7': {
        'system': {'name': 'mujoco', 'task': 'quadratic', 'model': 'pusher_arm', 'frame_skip': 5,
                   'dt': 0.05, 'episode_steps': 100,
                   'reward_target': [0.3, 0.4, -0.3, -1.0, 0.3, -0.5, 0.3] + [0.0] * 7},
        'data': {'episodes': 100, 'steps': 100},
        'evaluate': {'gym_episodes': 20, 'gym_steps': 100},
    },
}
"""The suite's arms: joints (2, 3, 7), state dims (4, 6, 14), each to an interior target."""

DATA_KINDS = ('random', 'noisy-energy', 'mixed')
"""Logs of each arm: uniform random commands, noisy demonstrations of the expert, half of each."""

_BEHAVIOR = {'noise_std': 0.1, 'slip': 0.05}


def is_config(arm: str) -> bool:
    """Whether an arm is given as a config file (a robot of your own) rather than by name."""
    return arm not in ARMS and Path(arm).suffix in ('.yaml', '.yml')


def arm_name(arm: str) -> str:
    """Return the name an arm's rows and run folders carry: its own, or its config's stem."""
    return Path(arm).stem if is_config(arm) else arm


def arm_setup(arm: str, behavior: str, base: Setup | None = None) -> Setup:
    """
    Return the learning sections of ``base`` (config/robot.yaml) with the arm's own sections.

    An arm given as a config file (a MuJoCo model of your robot: config/robot_mujoco.yaml) is
    that config with the suite's behaviour ``behavior`` logging it.
    """
    if is_config(arm):
        tree = load_setup(Path(arm)).to_tree()
    elif arm in ARMS:
        tree = (base or load_setup(packaged_config('robot.yaml'))).to_tree()
        tree['system'] = {}
        tree.update({k: dict(v) for k, v in ARMS[arm].items()})
    else:
        raise UsageError(f"arm must be one of {', '.join(ARMS)} or a config file, got {arm!r}")
    tree['behavior'] = {'kind': behavior, **_BEHAVIOR}
    tree['initial_state'] = {'kind': 'data'}
    return setup_from_tree(tree)


def widened(setup: Setup, width: float | None, transitions: int | None) -> Setup:
    """
    Return ``setup`` logging and judging over target ± ``width`` rad, ``transitions`` logged.

    Positions within ± width of system.reward_target, velocities within ± 0.1 rad/s (the
    default start box's), the same box for the logs and for the judged episodes; the episode
    count made so that episodes × system.episode_steps is ``transitions``. None keeps each.
    """
    over: dict[str, Any] = {'data': {}}
    if width is not None:
        target = np.asarray(setup.system.reward_target, dtype=np.float64)
        n = target.size // 2
        spread = np.concatenate([np.full(n, width), np.full(n, 0.1)])
        over['data'].update(initial_low=(target - spread).tolist(),
                            initial_high=(target + spread).tolist())
    if transitions is not None:
        steps = setup.system.episode_steps
        over['data'].update(episodes=max(1, transitions // steps), steps=steps)
    return setup.override(over)


def _fit_one(setup: Setup, data: Any, run: Path, seed: int) -> dict[str, Any]:
    """
    Fit one run and judge it: return, Ĵ, fit seconds (CPU), the process's peak memory so far.

    Model-based fits are judged candidate by candidate too (poem fit --judge): the rank
    correlation of Ĵ with the truth over the actors the fit considered.
    """
    cpu0 = time.process_time()
    judged = setup.method not in OFFLINE_RL
    summary = fit_run(setup, data, run, seed, judge=judged)
    cpu = time.process_time() - cpu0
    score = evaluate_run(run, setup)[make_system(setup).score()]
    judge = summary.get('judge', {}) if judged else {}
    return {'return': float(score), 'j_hat': summary.get('j_hat'),
            'spearman': judge.get('spearman'), 'fit_cpu_s': cpu,
            'peak_rss_mb': summary.get('peak_rss_mb'),
            'k_g': summary.get('components'), 'model_size': summary['model_size'],
            'model_size_unit': summary['model_size_unit']}


def check_choices(arms: Sequence[str], logs: Sequence[str], methods: Sequence[str]) -> None:
    """Refuse an empty or unknown arm, log or method before anything is generated."""
    for name, given, valid in (('--arms', arms, tuple(ARMS)), ('--logs', logs, DATA_KINDS),
                               ('--methods', methods, METHODS)):
        bad = [x for x in given if x not in valid and not (name == '--arms' and is_config(x))]
        if bad or not given:
            raise UsageError(
                f"{name} takes a comma list of {', '.join(valid)}, got {bad or list(given)}"
            )


def bench_arms(out: Path, arms: Sequence[str], kinds: Sequence[str], seeds: Sequence[int],
               methods: Sequence[str], baseline_steps: int,
               log: Callable[[str], None] = print,
               overrides: dict[str, Any] | None = None, width: float | None = None,
               transitions: int | None = None) -> dict[str, Any]:
    """
    Generate each arm's logs, fit every method at every seed, judge by MuJoCo rollouts.

    Runs go under ``out/ARM-KIND/METHOD-sSEED``; the result is also ``out/arms.json``.
    ``overrides`` (a partial config tree) go over every arm's setup (smaller sizes for a test);
    ``width`` and ``transitions`` widen the start box and size the logs (:func:`widened`).
    """
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    rows = []
    for given in arms:
        arm = arm_name(given)
        for kind in kinds:
            setup = widened(arm_setup(given, kind).override(overrides or {}), width, transitions)
            refs = references(setup)
            log(f'{arm} {kind}: zero {refs["zero"]:.4g}, expert {refs["expert"]:.4g},'
                f' LQR {refs["lqr"]:.4g} (R × {refs["lqr_r_scale"]:g})')
            for seed in seeds:
                data = generate(setup, seed=seed)
                behaviour = float(
                    np.mean(np.add.reduceat(data.rewards, np.flatnonzero(data.episode_starts)))
                )
                for method in methods:
                    over = {'method': method}
                    if method in ('td3bc', 'iql', 'cql', 'bc'):
                        over['baselines'] = {'steps': baseline_steps}
                    run = out / f'{arm}-{kind}' / f'{method}-s{seed}'
                    cell = _fit_one(setup.override(over), data, run, seed)
                    row = {'arm': arm, 'data': kind, 'method': method, 'seed': seed,
                           'transitions': len(data), 'behaviour': behaviour, **refs, **cell,
                           'cost_over_lqr': cell['return'] / refs['lqr']}
                    rows.append(row)
                    judged = ('' if cell['j_hat'] is None else
                              f", Ĵ {cell['j_hat']:.4g} (rank correlation with the truth over"
                              f" its candidates {cell['spearman']:.2f})")
                    log(f"  {method} seed {seed}: {cell['return']:.4g}"
                        f" ({row['cost_over_lqr']:.3g} × LQR){judged}, fit"
                        f" {cell['fit_cpu_s']:.1f} s CPU, process peak"
                        f" {cell['peak_rss_mb']:.0f} MiB")
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    result = {'rows': rows, 'peak_rss_mb': peak}
    (out / 'arms.json').write_text(json.dumps(result, indent=1))
    return result


def arms_table(result: dict[str, Any]) -> str:
    """Return the suite as a markdown table: a row per arm, log and method, seeds side by side."""
    cells: dict[tuple[str, str, str], list[dict[str, Any]]] = {}
    for row in result['rows']:
        cells.setdefault((row['arm'], row['data'], row['method']), []).append(row)
    lines = [
        '| arm | data | method | return per seed | × LQR (worst) | Ĵ per seed |'
        ' rank corr. Ĵ/truth per seed | zero | behaviour | LQR | fit CPU s |',
        '|---|---|---|---|---|---|---|---|---|---|---|',
    ]
    for (arm, kind, method), rows in cells.items():
        rows = sorted(rows, key=lambda r: r['seed'])
        first = rows[0]
        returns = ' '.join(f"{r['return']:.4g}" for r in rows)
        j_hats = ' '.join('–' if r.get('j_hat') is None else f"{r['j_hat']:.4g}" for r in rows)
        ranks = ' '.join('–' if r.get('spearman') is None else f"{r['spearman']:.2f}"
                         for r in rows)
        lines.append(
            f'| {arm} | {kind} | {method} | {returns}'
            f" | {max(r['cost_over_lqr'] for r in rows):.3g} | {j_hats} | {ranks} |"
            f" {first['zero']:.4g} |"
            f" {np.mean([r['behaviour'] for r in rows]):.4g} | {first['lqr']:.4g} |"
            f" {np.mean([r['fit_cpu_s'] for r in rows]):.0f} |"
        )
    return '\n'.join(lines)
