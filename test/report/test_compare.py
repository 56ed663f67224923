"""
`poem compare`: every cell a real fit + evaluation in a child process.

Failures kept in the table.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
from poem_ros.bags import write_bag
from poem_ros.envs.generators import generate
from poem_ros.report.compare import compare, markdown_table, merge, normalised_table, plot_compare
from poem_ros.settings import load_setup
import pytest

pytestmark = pytest.mark.slow

SMALL = """\
/**:
  ros__parameters:
    mixture:
      components: [{k}]
    transition:
      integral: unscented
    guard:
      ensemble: 1
    nopg:
      cv_bandwidths: 6
    evaluate:
      gym_episodes: 2
"""


@pytest.fixture(scope='module')
def result(tmp_path_factory):
    root = tmp_path_factory.mktemp('compare')
    cfg = load_setup(None)
    bag = root / 'grid'
    write_bag(bag, generate(cfg, grid=(6, 6, 3), seed=0), cfg)
    ok, too_big = root / 'ok.yaml', root / 'big.yaml'
    ok.write_text(SMALL.format(k=4))
    too_big.write_text(SMALL.format(k=60))
    res = compare(
        {'grid': bag},
        ['nopg', 'poem'],
        [0],
        {'nopg': ok, 'poem': too_big},
        root / 'out',
        'hanging_down_500',
        iterations=3,
    )
    return root, res


def test_every_cell_is_a_finished_run_with_its_figures(result) -> None:
    root, res = result
    agg = res['table']['grid']['nopg']
    assert agg['seeds'] == 1 and agg['gradient_steps'] == 3
    assert agg['mean'] < 0 and agg['peak_mb'] > 0 and agg['wall_s'] > 0
    run = root / 'out' / 'runs' / 'grid' / 'nopg' / 'seed_0'
    summary = json.loads((run / 'summary.json').read_text())
    assert summary['method'] == 'nopg' and summary['model_size'] == 6 * 6 * 3
    assert summary['model_size_unit'] == 'kernels' and 'components' not in summary
    assert (run / 'actor.pt2').is_file()
    assert json.loads((root / 'out' / 'compare.json').read_text())['table'] == json.loads(
        json.dumps(res['table'])
    )


def test_a_failing_method_is_reported_in_the_table_not_raised(result) -> None:
    _, res = result
    agg = res['table']['grid']['poem']
    assert agg['seeds'] == 0 and 'cannot support 60 components' in agg['errors'][0]
    table = markdown_table(res)
    assert '| grid | nopg |' in table and '| grid | poem | failed:' in table


def test_plot_renders(result, tmp_path: Path) -> None:
    _, res = result
    path = plot_compare(res, tmp_path / 'c.png')
    assert path.read_bytes()[:8] == b'\x89PNG\r\n\x1a\n'
    with_line = plot_compare(res, tmp_path / 'r.png', {'DP oracle': -301.0})
    assert with_line.read_bytes()[:8] == b'\x89PNG\r\n\x1a\n'


def test_references_are_listed_as_given(result) -> None:
    _, res = result
    table = markdown_table(res, {'DP oracle': -301.0})
    assert table.rstrip().endswith(f"DP oracle: {res['score']} -301.0 (given, not measured here)")
    assert 'DP oracle' not in markdown_table(res)


def test_a_d3rlpy_baseline_is_a_cell_like_any_other(tmp_path: Path) -> None:
    pytest.importorskip('d3rlpy')
    cfg = load_setup(None)
    bag = tmp_path / 'grid'
    write_bag(bag, generate(cfg, grid=(5, 5, 3), seed=0), cfg)
    config = tmp_path / 'bc.yaml'
    config.write_text(
        SMALL.format(k=4) + '    baselines:\n      steps: 20\n      steps_per_epoch: 10\n'
    )
    res = compare(
        {'grid': bag}, ['bc'], [0], {'bc': config}, tmp_path / 'out', 'hanging_down_500', threads=1
    )
    agg = res['table']['grid']['bc']
    assert agg['seeds'] == 1 and agg['gradient_steps'] == 20 and res['cells'][0]['model_size'] > 0
    assert np.isfinite(agg['mean']) and '| grid | bc |' in markdown_table(res)


def test_merge_re_aggregates_cells_and_refuses_a_cell_twice(result, tmp_path: Path) -> None:
    _, res = result
    other = json.loads(json.dumps(res))
    other['methods'] = ['semi']
    other['cells'] = [
        {**c, 'method': 'semi', 'seed': 1} for c in res['cells'] if c['method'] == 'nopg'
    ]
    merged = merge([res, other])
    assert merged['methods'] == ['nopg', 'poem', 'semi']
    assert merged['table']['grid']['nopg'] == res['table']['grid']['nopg']
    assert merged['table']['grid']['semi']['mean'] == res['table']['grid']['nopg']['mean']
    assert '| grid | semi |' in markdown_table(merged)
    assert plot_compare(merged, tmp_path / 'm.png').is_file()
    with pytest.raises(ValueError, match='appears in more than one result'):
        merge([res, res])
    rerun = json.loads(json.dumps(res))
    rerun['cells'] = [{**c, 'method': 'poem', res['score']: -400.0}
                      for c in res['cells'] if c['method'] == 'nopg']
    fixed = merge([res, rerun])
    assert fixed['table']['grid']['poem']['mean'] == -400.0  # the failed cell, measured again
    assert merge([rerun, res])['table']['grid']['poem']['mean'] == -400.0


def test_a_gymnasium_score_is_not_shown_twice() -> None:
    agg = {
        'seeds': 1,
        'mean': 9000.0,
        'std': 0.0,
        'min': 9000.0,
        'max': 9000.0,
        'values': [9000.0],
        'gym_mean_1000': 9000.0,
        'gradient_steps': 0,
        'wall_s': 20.0,
        'peak_mb': 700.0,
    }
    table = markdown_table({'score': 'gym_mean_1000', 'table': {'idp': {'averager': agg}}})
    assert table.splitlines()[0].count('gym_mean_1000') == 1
    assert '| idp | averager | 9000.0 ± 0.0 (n=1) | 9000.0 … 9000.0 | 0 | 20 | 700 |' in table


def test_locomotion_rows_are_normalised_as_d4rl_and_against_what_was_measured_here() -> None:
    row = {'seeds': 1, 'random_return_here': -300.0}
    res = {'table': {'hc': {'iql': {**row, 'mean': 100.0, 'd4rl_score': 3.0},
                            'rollout': {**row, 'mean': 500.0, 'd4rl_score': 6.2}},
                     'pendulum': {'iql': {'seeds': 1, 'mean': -400.0}}}}
    lines = normalised_table(res)
    assert lines[2] == '| hc | iql | 3.0 | 50.0 | -300.0 | 500.0 |'
    assert lines[3] == '| hc | rollout | 6.2 | 100.0 | -300.0 | 500.0 |'
    assert len(lines) == 4  # a dataset without D4RL's constants has no row
