"""
Seconds per optimisation iteration and peak memory against the number of transitions n.

POEM's iteration works on k components whatever n is; NOPG's on an n × n matrix. Each (method, n)
is measured in a child process (``python -m poem_ros.report.scaling``) so its peak resident
memory is its own; sizes stop growing for a method once one iteration takes longer than the cap
or its n × n matrices would not fit in memory.
"""

from __future__ import annotations

import argparse
from collections.abc import Callable
import json
import os
from pathlib import Path
import resource
import time
from typing import Any

import numpy as np
from poem_ros.envs.generators import generate
from poem_ros.envs.systems import make_system
from poem_ros.learn.estimators import build_objective
from poem_ros.scale.children import last_error_line, run_module
from poem_ros.settings import load_setup, Setup
import torch

__all__ = ['measure', 'nopg_bytes', 'plot_scaling', 'scaling', 'step_overrides']


def nopg_bytes(n: int, sparse_k: int, chunk: int) -> int:
    """
    Rough peak bytes of one NOPG iteration.

    Dense P and its LU, or row chunks with their graph.
    """
    if sparse_k and sparse_k < n:
        return 8 * (6 * chunk * n + 3 * n * sparse_k)
    return 8 * (3 * n * n + 6 * chunk * n)


def _data(cfg: Setup, n: int, seed: int) -> Any:
    """Return n one-step pendulum transitions: uniform states in the whole box, uniform torques."""
    low, high = make_system(cfg).state_box()
    box = cfg.override({'data': {'initial_low': low.tolist(), 'initial_high': high.tolist()}})
    return generate(box, episodes=n, steps=1, behavior='random', seed=seed)


def measure(config: Path | None, method: str, n: int, iterations: int, seed: int,
            overrides: dict[str, Any]) -> dict[str, Any]:
    """
    Build the method's problem on n transitions and time ``iterations`` gradient steps.

    In this process.
    """
    cfg = load_setup(config, overrides={**overrides, 'method': method})
    data = _data(cfg, n, seed)
    t0 = time.perf_counter()
    problem = build_objective(cfg, data, seed)
    build = time.perf_counter() - t0
    times = []
    for _ in range(iterations):
        t1 = time.perf_counter()
        problem.actor.zero_grad(set_to_none=True)
        problem.objective.backward(problem.actor)
        times.append(time.perf_counter() - t1)
    return {
        'method': method,
        'n': n,
        'build_s': build,
        'seconds_per_iteration': min(times),
        'iteration_times': times,
        'peak_mb': resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0,
        'threads': torch.get_num_threads(),
    }


def _child(
    config: Path | None,
    method: str,
    n: int,
    iterations: int,
    seed: int,
    overrides: dict[str, Any],
    threads: int,
) -> dict[str, Any]:
    """:func:`measure` in a fresh interpreter; an error comes back as its last line."""
    args = [
        '--method',
        method,
        '--n',
        str(n),
        '--iterations',
        str(iterations),
        '--seed',
        str(seed),
        '--overrides',
        json.dumps(overrides),
    ]
    if config is not None:
        args += ['--config', str(config)]
    proc = run_module('poem_ros.report.scaling', args, threads)
    if proc.returncode != 0:
        return {'method': method, 'n': n, 'error': last_error_line(proc)}
    return json.loads(proc.stdout.strip().splitlines()[-1])


def _available_bytes() -> int:
    """Memory the kernel says is available now."""
    for line in Path('/proc/meminfo').read_text().splitlines():
        if line.startswith('MemAvailable:'):
            return int(line.split()[1]) * 1024
    return 8 << 30


def step_overrides(nopg_sparse_k: int) -> dict[str, dict[str, Any]]:
    """
    Return each method's overrides for timing its gradient step, not its start.

    One mixture and no pessimism for POEM and semi; NOPG's sparse P; the averager at k_g 40
    without its value-iteration start (no distillation).
    """
    return {
        'poem': {'guard': {'ensemble': 1, 'pessimism': 0.0}},
        'semi': {'guard': {'ensemble': 1, 'pessimism': 0.0}},
        'nopg': {'nopg': {'sparse_k': nopg_sparse_k}},
        'averager': {'averager': {'components': [40], 'distil_steps': 0}},
    }


def scaling(config: Path | None, methods: list[str], sizes: list[int], iterations: int, seed: int,
            overrides: dict[str, dict[str, Any]], cap_s: float, threads: int = 2,
            log: Callable[[str], None] = lambda _: None) -> dict[str, Any]:
    """Every method at every size until the cap or memory stops it; rows in measurement order."""
    rows: list[dict[str, Any]] = []
    for method in methods:
        stopped = ''
        for n in sorted(sizes):
            if stopped:
                rows.append({'method': method, 'n': n, 'skipped': stopped})
                continue
            over = overrides.get(method, {})
            if method == 'nopg':
                nopg = over.get('nopg', {})
                need = nopg_bytes(n, int(nopg.get('sparse_k', 0)), int(nopg.get('chunk', 1024)))
                if need > 0.8 * _available_bytes():
                    stopped = (
                        f'needs about {need / 2**30:.1f} GiB, more than this machine has free'
                    )
                    rows.append({'method': method, 'n': n, 'skipped': stopped})
                    log(f'{method} n={n}: skipped ({stopped})')
                    continue
            row = _child(config, method, n, iterations, seed, over, threads)
            rows.append(row)
            if 'error' in row:
                log(f"{method} n={n}: {row['error']}")
                stopped = 'a smaller size failed'
                continue
            log(
                f"{method} n={n}: {row['seconds_per_iteration']:.4g} s/iteration, peak"
                f" {row['peak_mb']:.0f} MB, build {row['build_s']:.1f} s"
            )
            if row['seconds_per_iteration'] > cap_s:
                stopped = (
                    f'n={n} took {row["seconds_per_iteration"]:.0f} s per iteration (cap'
                    f' {cap_s:.0f} s)'
                )
    return {'sizes': sorted(sizes), 'methods': methods, 'iterations': iterations, 'rows': rows}


def plot_scaling(result: dict[str, Any], path: Path) -> Path:
    """Log-log seconds per iteration and peak memory against n, with n¹ and n² guides."""
    import matplotlib  # heavy; loaded only where a figure is drawn
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt  # after matplotlib.use: the headless backend
    fig, axes = plt.subplots(1, 2, figsize=(10, 4))
    for method in result['methods']:
        ok = [r for r in result['rows'] if r['method'] == method and 'seconds_per_iteration' in r]
        if not ok:
            continue
        n = np.array([r['n'] for r in ok], dtype=float)
        axes[0].loglog(n, [r['seconds_per_iteration'] for r in ok], 'o-', label=method)
        axes[1].loglog(n, [r['peak_mb'] for r in ok], 'o-', label=method)
    nopg = [r for r in result['rows'] if r['method'] == 'nopg' and 'seconds_per_iteration' in r]
    if nopg:
        n0, t0 = nopg[0]['n'], nopg[0]['seconds_per_iteration']
        grid = np.array(result['sizes'], dtype=float)
        axes[0].loglog(grid, t0 * (grid / n0) ** 2, 'k:', lw=0.8, label='∝ n²')
    axes[0].set(
        xlabel='transitions n', ylabel='seconds per iteration', title='cost of one gradient step'
    )
    axes[1].set(xlabel='transitions n', ylabel='peak resident memory (MB)', title='memory')
    for ax in axes:
        ax.grid(True, which='both', alpha=0.3)
        ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def _main() -> int:
    """Child-process entry: measure one (method, n) and print it as JSON."""
    p = argparse.ArgumentParser(description='one scaling measurement (used by poem bench scaling)')
    p.add_argument('--config', type=Path)
    p.add_argument('--method', required=True)
    p.add_argument('--n', type=int, required=True)
    p.add_argument('--iterations', type=int, default=3)
    p.add_argument('--seed', type=int, default=0)
    p.add_argument('--overrides', default='{}')
    a = p.parse_args()
    torch.set_num_threads(max(1, int(os.environ.get('OMP_NUM_THREADS', '2'))))
    print(
        json.dumps(
            measure(a.config, a.method, a.n, a.iterations, a.seed, json.loads(a.overrides)),
            default=float,
        )
    )
    return 0


if __name__ == '__main__':
    raise SystemExit(_main())
