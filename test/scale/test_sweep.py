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


def test_a_failed_trial_is_reported_and_the_sweep_goes_on(local) -> None:
    root, proc = local
    cells = scores(root / 'out')
    assert 'cannot support 60 components' in cells['grid', 'poem/k60', 0]
    assert '| grid | poem/k60 | failed:' in proc.stdout
    assert '[4/4]' in proc.stderr


def test_the_variant_configs_hold_their_overrides(local) -> None:
    root, _ = local
    text = (root / 'out' / 'configs' / 'poem-k60.yaml').read_text()
    assert 'components:\n      - 60' in text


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
    deadline = time.monotonic() + 300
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
    (tmp_path / 'grid').mkdir()
    spec = tmp_path / 'spec.yaml'
    spec.write_text(text)
    with pytest.raises(UsageError) as err:
        load_spec(spec)
    assert fragment in str(err.value)


def test_without_ray_auto_runs_serially_and_ray_names_the_extra(tmp_path: Path) -> None:
    spec = make_sweep(tmp_path, variants='  k4: {mixture.components: [4]}\n', seeds='[0]')
    without = (
        "import sys; sys.modules['ray'] = None; from poem_ros.cli.main import main;"
        ' sys.exit(main())'
    )

    def sweep(*args: str) -> subprocess.CompletedProcess[str]:
        return subprocess.run(
            [sys.executable, '-c', without, 'sweep', str(spec), *args],
            cwd=tmp_path,
            env=ENV,
            capture_output=True,
            text=True,
            timeout=300,
            check=False,
        )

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
