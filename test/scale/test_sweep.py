"""
`poem sweep` on the local engine.

The spec is checked, failures stay in the table, a killed sweep resumes.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
import signal
import subprocess
import sys
import time

from hang_guard import HANG_S, run_child
from poem_ros.errors import UsageError
from poem_ros.scale.sweep import load_spec
import pytest
from sweep_helpers import ENV, make_sweep, poem, scores


@pytest.fixture(scope='module')
def local(tmp_path_factory):
    """One local sweep: two variants (one that no data supports) × two seeds."""
    root = tmp_path_factory.mktemp('sweep')
    spec = make_sweep(
        root, variants='  k4: {mixture.components: [4]}\n  k60: {mixture.components: [60]}\n'
    )
    proc = poem(root, 'sweep', spec, '--out', 'out', '--engine', 'local')
    assert proc.returncode == 0, proc.stderr
    return root, proc


@pytest.mark.slow
def test_every_trial_is_a_run_and_a_record(local) -> None:
    root, proc = local
    cells = scores(root / 'out')
    assert set(cells) == {('grid', f'poem/{v}', s) for v in ('k4', 'k60') for s in (0, 1)}
    for seed in (0, 1):
        assert isinstance(cells['grid', 'poem/k4', seed], float)
        run = root / 'out' / 'runs' / 'grid' / 'poem' / 'k4' / f'seed_{seed}'
        assert json.loads((run / 'summary.json').read_text())['components'] == 4
        assert any(run.rglob('events.out.tfevents.*'))
    assert '| grid | poem/k4 |' in (root / 'out' / 'compare.md').read_text()
    assert (root / 'out' / 'compare.png').read_bytes()[:4] == b'\x89PNG'


@pytest.mark.slow
def test_a_failed_trial_is_reported_and_the_sweep_goes_on(local) -> None:
    root, proc = local
    cells = scores(root / 'out')
    assert 'cannot support 60 components' in cells['grid', 'poem/k60', 0]
    assert '| grid | poem/k60 | failed:' in proc.stdout
    assert '[4/4]' in proc.stderr


@pytest.mark.slow
def test_the_variant_configs_hold_their_overrides(local) -> None:
    root, _ = local
    text = (root / 'out' / 'configs' / 'poem-k60.yaml').read_text()
    assert 'components:\n      - 60' in text


@pytest.mark.slow
def test_an_existing_sweep_needs_resume_and_the_same_spec(local) -> None:
    root, _ = local
    again = poem(root, 'sweep', 'spec.yaml', '--out', 'out', '--engine', 'local')
    assert again.returncode == 2 and '--resume' in again.stderr
    other = root / 'other.yaml'
    other.write_text((root / 'spec.yaml').read_text().replace('seeds: [0, 1]', 'seeds: [0, 2]'))
    changed = poem(root, 'sweep', other, '--out', 'out', '--engine', 'local', '--resume')
    assert changed.returncode == 2 and 'differs from the spec' in changed.stderr
    refused = poem(
        root, 'sweep', 'spec.yaml', '--out', 'fresh', '--engine', 'local', '--cpus-per-trial', '0'
    )
    assert (
        refused.returncode == 2 and not (root / 'fresh').exists()
    )  # refused before anything is written


@pytest.mark.slow
def test_a_killed_sweep_resumes_without_redoing_a_finished_trial(tmp_path: Path) -> None:
    spec = make_sweep(tmp_path)
    cmd = [
        sys.executable,
        '-m',
        'poem_ros.cli.main',
        'sweep',
        str(spec),
        '--out',
        'out',
        '--engine',
        'local',
    ]
    proc = subprocess.Popen(
        cmd,
        cwd=tmp_path,
        env=ENV,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        start_new_session=True,
    )
    first = tmp_path / 'out' / 'runs' / 'grid' / 'poem' / 'k3' / 'seed_0.json'
    deadline = time.monotonic() + HANG_S
    while not first.is_file() and time.monotonic() < deadline and proc.poll() is None:
        time.sleep(0.2)
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()
    assert first.is_file(), 'the first trial never finished'
    kept = first.read_text(), first.stat().st_mtime_ns
    assert not (tmp_path / 'out' / 'compare.json').exists()
    resumed = poem(tmp_path, 'sweep', spec, '--out', 'out', '--engine', 'local', '--resume')
    assert resumed.returncode == 0, resumed.stderr
    assert 'resuming: 1 of 4 trials finished already, 3 to run' in resumed.stderr
    assert (first.read_text(), first.stat().st_mtime_ns) == kept
    cells = scores(tmp_path / 'out')
    assert len(cells) == 4 and all(isinstance(v, float) for v in cells.values())


@pytest.mark.parametrize(
    'text, fragment',
    [
        ('datasets: {grid: nowhere}\nmethods: [poem]\n', 'dataset bag not found'),
        ('datasets: {grid: grid}\nmethods: [poem, magic]\n', 'unknown: magic'),
        ('datasets: {grid: grid}\nmethods: [poem]\nseeds: 0\n', 'seeds must be'),
        (
            'datasets: {grid: grid}\nmethods: [poem]\nvariants: {big: {mixture.nothing: 3}}\n',
            "variant 'big' for poem",
        ),
        (
            (
                'datasets: {grid: grid}\nmethods: [poem]\nvariants: {big: {mixture.components:'
                ' [0]}}\n'
            ),
            "variant 'big'",
        ),
        ('datasets: {grid: grid}\nmethods: [poem]\nrepeat: 3\n', 'unknown key(s) repeat'),
    ],
)
def test_a_bad_spec_is_refused_before_anything_runs(
    tmp_path: Path, text: str, fragment: str
) -> None:
    assert fragment in _refusal(tmp_path, text)


def _refusal(tmp_path: Path, text: str) -> str:
    """Return the UsageError line load_spec refuses ``text`` with (a bag folder grid beside)."""
    (tmp_path / 'grid').mkdir()
    spec = tmp_path / 'spec.yaml'
    spec.write_text(text)
    with pytest.raises(UsageError) as err:
        load_spec(spec)
    return str(err.value)


@pytest.mark.slow
def test_without_ray_auto_runs_serially_and_ray_names_the_extra(tmp_path: Path) -> None:
    spec = make_sweep(tmp_path, variants='  k4: {mixture.components: [4]}\n', seeds='[0]')
    without = (
        "import sys; sys.modules['ray'] = None; from poem_ros.cli.main import main;"
        ' sys.exit(main())'
    )

    def sweep(*args: str) -> subprocess.CompletedProcess[str]:
        return run_child([sys.executable, '-c', without, 'sweep', str(spec), *args], tmp_path, ENV)

    refused = sweep('--out', 'ray', '--engine', 'ray')
    assert (
        refused.returncode == 2
        and "pip install 'poem_ros[scale]'" in refused.stderr.strip().splitlines()[-1]
    )
    assert not (tmp_path / 'ray').exists()
    serial = sweep('--out', 'auto')
    assert serial.returncode == 0, serial.stderr
    assert json.loads((tmp_path / 'auto' / 'compare.json').read_text())['engine'] == 'local'
    assert isinstance(scores(tmp_path / 'auto')['grid', 'poem/k4', 0], float)


@pytest.mark.parametrize(
    'text, fragment',
    [
        ('datasets: {../../escaped: grid}\nmethods: [poem]\n', "dataset name '../../escaped'"),
        ('datasets: {/tmp/escaped: grid}\nmethods: [poem]\n', "dataset name '/tmp/escaped'"),
        ('datasets: {..: grid}\nmethods: [poem]\n', "dataset name '..'"),
        ('datasets: {.hidden: grid}\nmethods: [poem]\n', "dataset name '.hidden'"),
        ('datasets: {grid: grid}\nmethods: [poem]\nvariants: {../up: {gamma: 0.9}}\n',
         "variant '../up' needs a plain name"),
        ('datasets: {grid: grid}\nmethods: [poem]\nseeds: 1000000000\n',
         '1000000000 seeds, more than the 1000'),
        ('datasets: {grid: grid}\nmethods: [poem]\nseeds: [-1]\n', 'distinct integers from 0'),
        ('datasets: {grid: grid}\nmethods: [poem]\nseeds: [4294967296]\n', 'to 4294967295'),
        ('datasets: {grid: grid}\nmethods: [poem]\nseeds: 2.5\n', 'seeds must be a count'),
        ('datasets: {grid: grid}\nmethods: [poem]\niterations: 100000000000000000000\n',
         'iterations must be at most 10000000'),
        ('datasets: {grid: grid}\nmethods: [poem]\nvariants:\n  v: &v {a: *v}\n',
         'YAML aliases (*v) are not accepted'),
        ('datasets: {grid: grid}\nmethods: [poem]\nvariants:\n  v: ' + '{a: ' * 5000 + '1'
         + '}' * 5000 + '\n', 'nested more than 32 levels deep'),
        ('datasets: {grid: grid}\nmethods: [poem]\nvariants: {v: {optimizer: 5, optimizer.lr: 1}}'
         '\n', "variant 'v': config key 'optimizer' is given both as a value and as the section"),
        ('datasets: {grid: grid}\nmethods: [poem]\nvariants: {v: {optimizer.lr: 1.0e+308}}\n',
         "'optimizer.lr' must be at most 10"),
        ('datasets: {grid: grid}\nmethods: 5\n', 'methods must list some of'),
        ('datasets: {grid: grid}\nmethods: [poem]\nconfig: [a, b]\n', 'config must be a file'),
        ('datasets: 5\nmethods: [poem]\n', 'datasets must map names to bags'),
        ('datasets: {grid: 5}\nmethods: [poem]\n', "dataset 'grid' must be a bag path"),
        ('datasets: {grid: grid}\nmethods: [poem]\n1: 2\n', 'unknown key(s) 1'),
    ],
)
def test_a_hostile_spec_is_one_line_before_anything_runs(
    tmp_path: Path, text: str, fragment: str
) -> None:
    line = _refusal(tmp_path, text)
    assert fragment in line and '\n' not in line, line


def test_a_spec_that_is_not_utf8_is_a_usage_error(tmp_path: Path) -> None:
    spec = tmp_path / 'spec.yaml'
    spec.write_bytes(b'datasets: {grid: grid}  # caf\xe9\nmethods: [poem]\n')
    with pytest.raises(UsageError, match='is not UTF-8 text'):
        load_spec(spec)


def test_names_are_plain_folders_and_bags_named_by_folder_stay_so(tmp_path: Path) -> None:
    from poem_ros.scale.sweep import plain_name
    assert plain_name('grid-7500') and plain_name('k 4') and not plain_name('')
    for bad in ('..', '.', 'a/b', '/abs', '.hidden', 'tab\there', 'x' * 101):
        assert not plain_name(bad), bad
    (tmp_path / 'grid').mkdir()
    spec = tmp_path / 'spec.yaml'
    spec.write_text('datasets: [grid, ./grid]\nmethods: [poem]\n')
    assert list(load_spec(spec).datasets) == ['grid', 'grid-2']


def test_a_dataset_name_outside_out_writes_nothing_anywhere(tmp_path: Path) -> None:
    work = tmp_path / 'a' / 'b'
    (work / 'grid').mkdir(parents=True)
    (work / 'spec.yaml').write_text(
        'datasets: {../../escaped: grid}\nmethods: [poem]\nseeds: [0]\niterations: 2\n'
    )
    proc = poem(work, 'sweep', 'spec.yaml', '--out', 'out', '--engine', 'local')
    assert proc.returncode == 2 and 'Traceback' not in proc.stderr, proc.stderr
    assert "dataset name '../../escaped'" in proc.stderr.strip().splitlines()[-1]
    assert not (work / 'out').exists() and not (tmp_path / 'escaped').exists()
    assert sorted(p.name for p in tmp_path.rglob('*')) == ['a', 'b', 'grid', 'spec.yaml']


@pytest.mark.slow
def test_a_sweeps_compare_json_merges_into_a_table(local) -> None:
    root, _ = local
    merged = poem(root, 'compare', '--merge', 'out/compare.json', '--out', 'merged')
    assert merged.returncode == 0, merged.stderr
    assert '| grid | poem/k4 |' in (root / 'merged' / 'compare.md').read_text()
