"""A tiny pendulum bag and sweep spec shared by the engine and sweep tests (seconds per trial)."""

from __future__ import annotations

import json
import os
from pathlib import Path
import subprocess
import sys
from typing import Any

from hang_guard import run_child
from poem_ros.bags import write_bag
from poem_ros.envs.generators import generate
from poem_ros.settings import load_setup

SMALL = """\
/**:
  ros__parameters:
    mixture:
      components: [4]
    transition:
      integral: unscented
    guard:
      ensemble: 1
      holdout_fraction: 0.0
    evaluate:
      gym_episodes: 2
"""

ENV = {**os.environ, 'RAY_USAGE_STATS_ENABLED': '0', 'PYTHONUNBUFFERED': '1'}


def make_sweep(
    root: Path,
    variants: str = '  k3: {mixture.components: [3]}\n  k4: {mixture.components: [4]}\n',
    seeds: str = '[0, 1]',
) -> Path:
    """
    Return a grid bag, a config and a spec (two variants × two seeds unless told) in ``root``.

    Returns the spec.
    """
    root.mkdir(parents=True, exist_ok=True)
    (root / 'small.yaml').write_text(SMALL)
    cfg = load_setup(root / 'small.yaml')
    write_bag(root / 'grid', generate(cfg, grid=(8, 8, 3), seed=0), cfg)
    spec = root / 'spec.yaml'
    spec.write_text(
        f'datasets: {{grid: grid}}\nmethods: [poem]\nseeds: {seeds}\nconfig: small.yaml\n'
        f'iterations: 3\nvariants:\n{variants}'
    )
    return spec


def poem(cwd: Path, *args: object) -> subprocess.CompletedProcess[str]:
    """`python -m poem_ros.cli.main ARGS` in cwd, output captured; its group killed if hung."""
    return run_child([sys.executable, '-m', 'poem_ros.cli.main', *map(str, args)], cwd, ENV)


def scores(out: Path) -> dict[tuple[str, str, int], Any]:
    """(dataset, method, seed) → the score of every cell of OUT/compare.json (or its error)."""
    result = json.loads((out / 'compare.json').read_text())
    return {(c['dataset'], c['method'], c['seed']): c.get(result['score'], c.get('error'))
            for c in result['cells']}
