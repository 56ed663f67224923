"""
A compare's trials read each bag once: every fit is told the cache folder and takes the bag there.

The cache is made before the compare, of the bag's transitions less the last 40 (under the bag's
true key): every trial fits exactly those, so none read the bag itself, and the file is untouched
(a fit that refused it would have written it again).
"""

from __future__ import annotations

import json
from pathlib import Path

from poem_ros.bags.cache import cache_file, cache_key, save_cached
from poem_ros.bags.reader import bag_info, read_bag
from poem_ros.bags.writer import write_bag
from poem_ros.core.dataset import Transitions
from poem_ros.envs.generators import generate
from poem_ros.report.compare import compare, plan
from poem_ros.settings import load_setup
import pytest

pytestmark = pytest.mark.slow
FIELDS = ('states', 'actions', 'rewards', 'next_states', 'terminated', 'truncated', 'episodes')

SMALL = """\
/**:
  ros__parameters:
    mixture:
      components: [3]
    transition:
      integral: unscented
    guard:
      ensemble: 1
    nopg:
      cv_bandwidths: 4
    evaluate:
      gym_episodes: 1
"""


def test_every_trial_takes_the_bag_from_one_cache(tmp_path: Path) -> None:
    cfg = load_setup(None)
    bag, cache, small = tmp_path / 'grid', tmp_path / 'cache', tmp_path / 'small.yaml'
    write_bag(bag, generate(cfg, grid=(10, 10, 3), seed=0), cfg)
    small.write_text(SMALL)
    configs = {'nopg': small, 'poem': small}
    trials = plan({'grid': bag}, ['nopg', 'poem'], [0, 1], configs, tmp_path / 'out', 1,
                  cache=cache)
    assert {t.cache for t in trials} == {str(cache.resolve())} and len(trials) == 4
    data, problems = read_bag(bag, cfg)
    key = cache_key(bag, load_setup(small))
    file = cache_file(bag, cache, key)
    fewer = Transitions(*(getattr(data, f)[:-40] for f in FIELDS))
    save_cached(file, key, fewer, problems)
    made = file.stat().st_mtime_ns
    result = compare({'grid': bag}, ['nopg', 'poem'], [0, 1], configs, tmp_path / 'out',
                     'hanging_down_500', iterations=1, cache=cache)
    assert len(result['cells']) == 4 and not [c for c in result['cells'] if 'error' in c]
    assert sorted(p.name for p in cache.iterdir()) == [file.name]
    assert file.stat().st_mtime_ns == made
    assert bag_info(bag, load_setup(small), cache)['cache']['state'] == 'current'
    for t in trials:
        summary = json.loads((Path(t.run) / 'summary.json').read_text())
        assert summary['transitions'] == len(fewer) == len(data) - 40
