"""
TensorBoard event files beside metrics.jsonl, readable by tensorboard's own reader.

With the fit's scalars.
"""

from __future__ import annotations

import json
from pathlib import Path

from poem_ros.envs.generators import generate
from poem_ros.learn.run import fit_run
from poem_ros.settings import load_setup
import pytest
from tiny_lqr import LQR
import torch


def test_a_fit_writes_event_files_tensorboard_reads(tmp_path: Path) -> None:
    accumulator = pytest.importorskip('tensorboard.backend.event_processing.event_accumulator')
    torch.set_num_threads(1)
    cfg = load_setup(
        None,
        overrides={
            **LQR,
            'mixture': {'components': [4]},
            'optimizer': {'iterations': 6},
            'transition': {'integral': 'unscented', 'support': 50},
            'guard': {'holdout_fraction': 0.3, 'eval_every': 2},
        },
    )
    fit_run(cfg, generate(cfg, episodes=40, steps=6, seed=0), tmp_path / 'run', seed=0)
    events = accumulator.EventAccumulator(str(tmp_path / 'run'))
    events.Reload()
    tags = set(events.Tags()['scalars'])
    assert {
        'fit/j_hat',
        'fit/grad_norm',
        'fit/j_holdout',
        'fit/seconds_per_iteration',
        'em/log_likelihood',
    } <= tags
    rows = [
        json.loads(line) for line in (tmp_path / 'run' / 'metrics.jsonl').read_text().splitlines()
    ]
    j_hat = events.Scalars('fit/j_hat')
    assert [e.step for e in j_hat] == [r['iteration'] for r in rows]
    assert [e.value for e in j_hat] == pytest.approx(
        [r['j_hat'] for r in rows], rel=1e-6
    )  # stored as float32
    likelihood = [e.value for e in events.Scalars('em/log_likelihood')]
    assert len(likelihood) > 1 and likelihood[-1] >= likelihood[0]
