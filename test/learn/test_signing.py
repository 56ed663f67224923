"""Signed runs: the learner's HMAC verifies, any change to the run or its name does not."""

from __future__ import annotations

import json
import os
from pathlib import Path

from node_helpers import linear_pendulum_run, seal
from poem_ros.errors import ConfigError, RunError
from poem_ros.learn.run_seal import read_sealed_run
from poem_ros.learn.signing import read_key
import pytest

KEY = b'k' * 32


def _run(tmp_path: Path, key: bytes | None = KEY) -> Path:
    """Return a pendulum run with a config.yaml, sealed (and signed with ``key``)."""
    run = linear_pendulum_run(tmp_path / 'runs' / 'run_0000', [-1.0, -0.5])
    (run / 'config.yaml').write_text('/**:\n  ros__parameters: {}\n')
    return seal(run, key)


def test_a_signed_run_verifies_and_unsigned_or_other_keys_do_not(tmp_path: Path) -> None:
    run = _run(tmp_path)
    assert read_sealed_run(run, run.parent, KEY).signed
    with pytest.raises(RunError, match='does not verify'):
        read_sealed_run(run, run.parent, b'x' * 32)
    unsigned = _run(tmp_path / 'u', None)
    with pytest.raises(RunError, match='not signed'):
        read_sealed_run(unsigned, unsigned.parent, KEY)


def test_a_tampered_summary_or_a_renamed_run_is_refused(tmp_path: Path) -> None:
    run = _run(tmp_path)
    summary = json.loads((run / 'summary.json').read_text())
    (run / 'config.yaml').write_text('/**:\n  ros__parameters: {gamma: 0.5}\n')
    summary['files']['config.yaml'] = __import__('hashlib').sha256(
        (run / 'config.yaml').read_bytes()).hexdigest()
    (run / 'summary.json').write_text(json.dumps(summary))  # hashes recomputed, signature kept
    with pytest.raises(RunError, match='does not verify'):
        read_sealed_run(run, run.parent, KEY)
    other = _run(tmp_path / 'b')
    moved = other.parent / 'run_0001'
    os.replace(other, moved)  # an old, genuinely signed run replayed under another name
    with pytest.raises(RunError, match='does not verify'):
        read_sealed_run(moved, moved.parent, KEY)


def test_keys_are_regular_files_of_at_least_16_bytes(tmp_path: Path) -> None:
    short = tmp_path / 'short'
    short.write_bytes(b'abc\n')
    with pytest.raises(ConfigError, match='at least 16'):
        read_key(short, 'learner.signing_key')
    with pytest.raises(ConfigError, match='No such file'):
        read_key(tmp_path / 'absent', 'learner.signing_key')
    good = tmp_path / 'key'
    good.write_bytes(KEY + b'\n')
    assert read_key(good, 'learner.signing_key') == KEY


def test_a_fit_with_a_signing_key_writes_a_run_the_key_verifies(tmp_path: Path) -> None:
    import torch
    from poem_ros.envs.generators import generate
    from poem_ros.learn.run import fit_run
    from poem_ros.settings import load_setup
    from tiny_lqr import LQR
    torch.set_num_threads(1)
    key = tmp_path / 'keys' / 'poem.key'
    key.parent.mkdir()
    key.write_bytes(KEY)
    tree = {**LQR, 'mixture': {'components': [3]}, 'optimizer': {'iterations': 2},
            'learner': {'signing_key': str(key)}}
    cfg = load_setup(None, overrides=tree)
    data = generate(cfg, episodes=40, steps=6, seed=0)
    run = tmp_path / 'runs' / 'run_0000'
    summary = fit_run(cfg, data, run, seed=0)
    assert set(summary['files']) == {'config.yaml', 'actor.state.pt', 'actor.pt2', 'actor.onnx',
                                     'gate_states.npz', 'support.npz'}
    assert read_sealed_run(run, run.parent, KEY).signed
    inside = tmp_path / 'runs' / 'poem.key'
    inside.write_bytes(KEY)
    with pytest.raises(ConfigError, match='inside'):
        fit_run(load_setup(None, overrides={**tree, 'learner': {'signing_key': str(inside)}}),
                data, tmp_path / 'runs' / 'run_0001', seed=0)


def test_a_group_readable_signing_key_is_warned_as_the_servers_trusted_key_is(
        tmp_path: Path) -> None:
    from poem_ros.learn.run import signing_key_of
    from poem_ros.learn.signing import serving_key
    from poem_ros.settings import load_setup
    key = tmp_path / 'keys' / 'key'
    key.parent.mkdir()
    key.write_bytes(os.urandom(32).hex().encode())
    cfg = load_setup(None, overrides={'learner': {'signing_key': str(key)}})
    for mode, warned in ((0o600, False), (0o640, True), (0o604, True)):
        os.chmod(key, mode)
        said: list[str] = []
        assert signing_key_of(cfg, tmp_path / 'runs' / 'r0', said.append) is not None
        _, server_said = serving_key(str(key), tmp_path / 'runs')
        assert bool(said) == warned == bool(server_said), (oct(mode), said, server_said)
        assert all('readable by group or others' in line for line in said)
