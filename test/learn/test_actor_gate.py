"""
The load gate a run passes before it is served, without ROS.

Weights only, trusted whole, finite within the limits, saturation per command.
"""

from __future__ import annotations

import io
import json
import os
from pathlib import Path

from node_helpers import linear_pendulum_run, Payload, seal
from poem_ros.envs.systems import make_system, pendulum_system
from poem_ros.errors import ActorError, RunError
from poem_ros.learn.actor_gate import (check_actor, load_checked_actor, load_run_actor,
                                       probe_states, rebuild_actor)
from poem_ros.learn.run_seal import read_sealed_run
from poem_ros.settings import load_setup, packaged_config
import pytest
import torch


@pytest.fixture
def run(tmp_path: Path) -> Path:
    """Return a sealed pendulum run inside ``tmp_path/runs``."""
    return linear_pendulum_run(tmp_path / 'runs' / 'run_0000', [-1.0, -0.5])


class _Crafted(torch.nn.Module):
    """Exactly 0 at the zero state, 1e9·(θ + θ̇) everywhere else: full-torque positive feedback."""

    def forward(self, s: torch.Tensor) -> torch.Tensor:
        return 1e9 * (s[:, :1] + s[:, 1:2])


class _BangBang(torch.nn.Module):
    """Always at the torque limit: ±2 by the sign of θ + θ̇."""

    def forward(self, s: torch.Tensor) -> torch.Tensor:
        return 2.0 * torch.where(s[:, :1] + s[:, 1:2] >= 0, 1.0, -1.0).to(torch.float64)


@pytest.mark.parametrize('actor, fragment', [(_Crafted(), 'beyond the action limits'),
                                             (_BangBang(), 'at its action limit on 100%')])
def test_the_load_gate_refuses_actors_a_robot_must_not_run(tmp_path, actor, fragment: str) -> None:
    system = pendulum_system()
    probes = probe_states(*system.state_box())
    with pytest.raises(ActorError, match=fragment):
        check_actor(actor, tmp_path / 'bad', system, probes, max_saturated=0.95)
    good = linear_pendulum_run(tmp_path / 'good', [-2.0, -0.5])
    assert load_checked_actor(good, system, probes, max_saturated=0.95) is not None


def test_a_learners_run_is_rebuilt_from_weights_only_and_trusted_whole(tmp_path):
    """
    The actor is rebuilt from actor.state.pt, never from actor.pt2.

    A replaced actor.pt2 (a pickle payload) refuses the whole run, unopened; so does a run
    without summary.json or with a tampered state file.
    """
    run = linear_pendulum_run(tmp_path / 'run_0000', [-1.0, -0.3])
    system = pendulum_system()
    probes = probe_states(*system.state_box())
    served, sealed = load_checked_actor(run / 'actor.pt2', system, probes)
    assert sealed.sha('actor.pt2') and not sealed.signed
    x = torch.tensor([[0.5, 0.1]], dtype=torch.float64)
    gain = torch.tensor([[-1.0], [-0.3]], dtype=torch.float64)
    assert torch.allclose(served(x), 2.0 * torch.tanh((x @ gain) / 2))
    marker = tmp_path / 'marker'
    good_export = (run / 'actor.pt2').read_bytes()
    (run / 'actor.pt2').write_bytes(__import__('pickle').dumps(Payload(marker)))
    with pytest.raises(ActorError, match=r'actor\.pt2 does not match'):
        load_checked_actor(run, system, probes)
    assert not marker.exists()
    (run / 'actor.pt2').write_bytes(good_export)
    summary = json.loads((run / 'summary.json').read_text())
    summary['files']['actor.state.pt'] = '0' * 64
    (run / 'summary.json').write_text(json.dumps(summary))
    with pytest.raises(ActorError, match='does not match the SHA-256'):
        load_checked_actor(run, system, probes)
    (run / 'summary.json').unlink()
    with pytest.raises(ActorError, match='summary.json'):
        load_checked_actor(run, system, probes)


class _OneJointPinned(torch.nn.Module):
    """First actuator always at its upper limit, the second at rest."""

    def forward(self, s: torch.Tensor) -> torch.Tensor:
        return torch.stack([torch.ones_like(s[:, 0]), torch.zeros_like(s[:, 0])], dim=1)


def test_saturation_is_counted_per_command_not_per_state(tmp_path) -> None:
    cfg = load_setup(packaged_config('robot.yaml'))
    system = make_system(cfg)
    probes = probe_states(*system.state_box())
    assert check_actor(_OneJointPinned(), tmp_path / 'half', system, probes, 0.95) is not None
    with pytest.raises(ActorError, match='at its action limit on 50% of its commands'):
        check_actor(_OneJointPinned(), tmp_path / 'half', system, probes, 0.4)


def test_a_sealed_run_is_read_whole_and_rebuilt_from_the_checked_bytes(run: Path) -> None:
    sealed = read_sealed_run(run / 'actor.pt2', run.parent)
    assert set(sealed.data) == {'actor.state.pt', 'actor.pt2', 'actor.onnx'} and not sealed.signed
    module, _ = load_run_actor(run, run.parent)
    x = torch.tensor([[0.3, -0.2]], dtype=torch.float64)
    before = module(x)
    other = linear_pendulum_run(run.parent / 'other', [5.0, 5.0])
    good = sealed.data['actor.state.pt']
    os.replace(other / 'actor.state.pt', run / 'actor.state.pt')  # swapped after the check
    assert torch.equal(rebuild_actor(good)(x), before)  # what was checked is what is built


def test_an_actor_spec_asking_for_gigabytes_is_refused_before_allocation(run: Path) -> None:
    blob = torch.load(run / 'actor.state.pt', weights_only=True)
    spec = json.loads(blob['spec'])
    spec.update(kind='mlp', hidden=[40000] * 3)
    blob['spec'] = json.dumps(spec)
    buf = io.BytesIO()
    torch.save(blob, buf)
    (run / 'actor.state.pt').write_bytes(buf.getvalue())
    seal(run)
    with pytest.raises(RunError, match='from 1 to 4096'):
        load_run_actor(run)
