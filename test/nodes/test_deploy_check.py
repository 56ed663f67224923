"""
`poem deploy-check RUN BAG` end to end: a policy-server process answers the bag's states.

A bag of the run's own system passes with every command equal to the offline actor's; one logged
at another rate and one whose driver lists the joints in another order fail, each named.
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
from poem_cli import poem_here
from poem_ros.bags.cache import cache_file, cache_key
from poem_ros.bags.state_cache import KIND, load_state_log
from poem_ros.bags.writer import write_bag
from poem_ros.envs.generators import generate
from poem_ros.report.fresh_actor import fresh_actor
from poem_ros.settings import load_setup, packaged_config
import pytest

pytestmark = pytest.mark.slow


def _check(tmp_path: Path, run: Path, bag: Path, *more: str) -> tuple[int, dict]:
    """Run the check in this process; return its exit status and its JSON result."""
    done = poem_here(tmp_path, 'deploy-check', str(run), str(bag), '--states', '25', '--json',
                     *more, deadline=300)
    assert done.stdout.strip(), done.stderr
    return done.returncode, json.loads(done.stdout)


def test_a_pendulum_bag_passes_and_one_at_another_rate_is_refused(tmp_path: Path) -> None:
    cfg = load_setup(None)
    run = fresh_actor(cfg, tmp_path, 0)
    data = generate(cfg, episodes=3, steps=30, behavior='random', seed=1)
    write_bag(tmp_path / 'bag', data, cfg)
    cache = tmp_path / 'cache'
    rc, result = _check(tmp_path, run, tmp_path / 'bag', '--cache', str(cache))
    assert rc == 0 and result['ok'], result['report']
    key = cache_key(tmp_path / 'bag', cfg, KIND)  # the bag's states, kept as read
    assert load_state_log(cache_file(tmp_path / 'bag', cache, key), key, tmp_path / 'bag', cfg)
    assert result['figures']['replayed'] == 25 and result['figures']['largest_difference'] < 1e-6
    checks = {f['check'] for f in result['findings']}
    assert checks == {'contract', 'rate', 'joints', 'logged commands', 'support', 'parity'}
    fast = cfg.override({'system': {'dt': 0.004}})
    write_bag(tmp_path / 'bag250', data, fast)
    rc, result = _check(tmp_path, run, tmp_path / 'bag250', '--backend', 'onnxruntime',
                        '--cache', str(cache))
    assert rc == 1 and result['failed'] == ['rate'] and len(list(cache.iterdir())) == 2
    assert '250 Hz' in result['report'] and 'parity' not in result['failed']


def test_a_double_pendulum_bag_with_its_joints_in_another_order_is_refused(tmp_path: Path):
    pytest.importorskip('mujoco')
    cfg = load_setup(packaged_config('inverted_double_pendulum.yaml'))
    run = fresh_actor(cfg, tmp_path, 0)
    data = generate(cfg, episodes=2, steps=20, behavior='energy', seed=0)
    write_bag(tmp_path / 'bag', data, cfg)
    rc, result = _check(tmp_path, run, tmp_path / 'bag')
    assert rc == 0, result['report']
    order = [2, 1, 0, 5, 4, 3]  # hinge2, hinge, slider: each value stays with its joint
    swapped = dataclasses.replace(data, states=data.states[:, order],
                                  next_states=data.next_states[:, order])
    driver = cfg.override({'topics': {'joints': ['hinge2', 'hinge', 'slider']}})
    write_bag(tmp_path / 'swapped', swapped, driver)
    rc, result = _check(tmp_path, run, tmp_path / 'swapped')
    assert rc == 1 and result['failed'] == ['joints']
    assert "joint order: the bag lists ['hinge2', 'hinge', 'slider']" in result['report']
    assert np.isclose(result['figures']['largest_difference'], 0.0, atol=1e-6)
