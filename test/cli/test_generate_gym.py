"""`poem generate gym ENV`: a gymnasium task's log as D4RL made it, written as a bag."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from poem_cli import poem_here
from poem_ros.bags import read_transitions
from poem_ros.settings import load_setup, packaged_config
import pytest

pytest.importorskip('mujoco')


def test_a_random_hopper_log_is_written_and_read_back(tmp_path: Path) -> None:
    out = tmp_path / 'hopper-random'
    done = poem_here(tmp_path, 'generate', 'gym', 'Hopper-v5', '--transitions', 300,
                     '--out', out, '--seed', 2)
    assert done.returncode == 0, done.stderr
    assert 'wrote 300 transitions' in done.stdout and 'terminated' in done.stdout
    data = read_transitions([out], load_setup(packaged_config('hopper.yaml')))
    assert len(data) == 300 and data.states.shape[1] == 12 and data.actions.shape[1] == 3
    assert data.terminated.sum() >= 3 and np.all(np.abs(data.actions) <= 1)
    assert data.truncated[-1] or data.terminated[-1]


@pytest.mark.parametrize(('args', 'message'), [
    (['generate', 'gym', '--out', 'x'], 'needs ENV and --transitions'),
    (['generate', 'gym', 'Hopper-v5', '--out', 'x'], 'needs ENV and --transitions'),
    (['generate', 'pendulum', '--transitions', '5', '--out', 'x'], 'belong to poem generate gym'),
    (['generate', 'gym', 'Hopper-v5', '--transitions', '5', '--noise', '0.1', '--out', 'x'],
     'random policy has none'),
    (['generate', 'gym', 'Hopper-v5', '--transitions', '5', '--policy', 'no-run', '--out', 'x'],
     'not a finished run'),
    (['generate', 'gym', 'Hopper-v5', '--transitions', '5', '--config',
      str(packaged_config('half_cheetah.yaml')), '--out', 'x'], 'does not configure Hopper-v5'),
])
def test_a_wrong_gym_command_says_what_to_give(tmp_path: Path, args: list[str],
                                               message: str) -> None:
    done = poem_here(tmp_path, *args)
    assert done.returncode != 0 and message in done.stderr, done.stderr
    assert not (tmp_path / 'x').exists()
