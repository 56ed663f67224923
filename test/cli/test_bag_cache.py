"""
--cache DIR on the verbs that read bags: `bag export` writes and reuses it, `bag info` says so.

The exported transitions are the same with the cache, without it and from it.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
from poem_cli import poem_here
from poem_ros.bags.writer import write_bag
from poem_ros.envs.generators import generate
from poem_ros.settings import load_setup
import yaml


def _state(cwd: Path, bag: Path, cache: Path) -> str:
    out = poem_here(cwd, 'bag', 'info', bag, '--cache', cache, '--json')
    assert out.returncode == 0, out.stderr
    return json.loads(out.stdout)['cache']['state']


def test_export_keeps_and_reuses_the_cache_and_info_tells_it(tmp_path: Path) -> None:
    cfg = load_setup('config/pendulum.yaml')
    bag, cache = tmp_path / 'bag', tmp_path / 'cache'
    write_bag(bag, generate(cfg, grid=(6, 6, 2)), cfg)
    assert _state(tmp_path, bag, cache) == 'absent'
    plain = poem_here(tmp_path, 'bag', 'export', bag, '--out', tmp_path / 'plain.npz')
    assert plain.returncode == 0, plain.stderr
    assert not cache.exists()
    for name in ('first', 'second'):
        out = poem_here(tmp_path, 'bag', 'export', bag, '--out', tmp_path / f'{name}.npz',
                        '--cache', cache)
        assert out.returncode == 0 and 'poem: warning' not in out.stderr, out.stderr
        assert _state(tmp_path, bag, cache) == 'current'
    arrays = [np.load(tmp_path / f'{n}.npz') for n in ('plain', 'first', 'second')]
    for key in arrays[0].files:
        assert arrays[0][key].tobytes() == arrays[1][key].tobytes() == arrays[2][key].tobytes()
    other = tmp_path / 'other.yaml'
    tree = yaml.safe_load(Path('config/pendulum.yaml').read_text())
    tree['/**']['ros__parameters'].setdefault('topics', {})['joint_max_age'] = 0.5
    other.write_text(yaml.safe_dump(tree))
    info = poem_here(tmp_path, 'bag', 'info', bag, '--cache', cache, '--config', other, '--json')
    assert json.loads(info.stdout)['cache']['state'] == 'absent'  # other settings, other file


def test_fit_takes_the_cache_option(tmp_path: Path) -> None:
    out = poem_here(tmp_path, 'fit', '--help')
    assert out.returncode == 0 and '--cache DIR' in out.stdout
