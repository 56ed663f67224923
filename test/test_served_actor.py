"""The served actor on each backend, without ROS: onnxruntime only for the run's own actor.onnx."""

from __future__ import annotations

import shutil

from node_helpers import deployable_pendulum_run, linear_pendulum_run, seal
import numpy as np
from poem_ros.envs.systems import pendulum_system
from poem_ros.errors import ActorError
from poem_ros.learn.actor_gate import probe_states
from poem_ros.served_actor import load_served_actor
import pytest


@pytest.fixture
def probes() -> np.ndarray:
    """Return the pendulum's probe states."""
    return probe_states(*pendulum_system().state_box())


def test_both_backends_answer_the_same_commands(tmp_path, probes) -> None:
    rng = np.random.default_rng(0)
    run = deployable_pendulum_run(tmp_path / 'run', [-1.0, -0.5],
                                  rng.uniform([-np.pi, -8.0], [np.pi, 8.0], (500, 2)))
    system = pendulum_system()
    torch_actor = load_served_actor(run, system, probes, 'torch')
    onnx_actor = load_served_actor(run, system, probes, 'onnxruntime')
    assert (torch_actor.backend, onnx_actor.backend) == ('torch', 'onnxruntime')
    x = rng.uniform([-np.pi, -8.0], [np.pi, 8.0], (200, 2))
    want = 2.0 * np.tanh((x @ np.array([[-1.0], [-0.5]])) / 2.0)
    assert np.abs(onnx_actor.answer(x) - want).max() < 1e-12
    assert np.abs(torch_actor.answer(x) - want).max() < 1e-12
    assert onnx_actor.support is not None and not onnx_actor.support.outside(x[:5]).any()


def test_onnxruntime_refuses_a_run_without_its_own_actor_onnx(tmp_path, probes) -> None:
    system = pendulum_system()
    bare = linear_pendulum_run(tmp_path / 'bare', [-1.0, -0.5], onnx=False)
    assert load_served_actor(bare, system, probes, 'torch').support is None
    with pytest.raises(ActorError, match='has no actor.onnx.*policy_server.backend torch'):
        load_served_actor(bare, system, probes, 'onnxruntime')
    other = deployable_pendulum_run(tmp_path / 'other', [-2.0, -0.1])
    run = deployable_pendulum_run(tmp_path / 'run', [-1.0, -0.5])
    shutil.copy(other / 'actor.onnx', run / 'actor.onnx')
    seal(run)
    with pytest.raises(ActorError, match='exported from another actor.state.pt'):
        load_served_actor(run, system, probes, 'onnxruntime')
    assert load_served_actor(run, system, probes, 'torch').backend == 'torch'
    with pytest.raises(ActorError, match='backend must be one of'):
        load_served_actor(run, system, probes, 'tensorrt')


def test_a_contract_whose_dt_or_action_box_lie_is_refused_with_the_right_hashes(
        tmp_path, probes) -> None:
    """The Python server reads neither field, but a C++ consumer reads exactly those."""
    from dataclasses import replace

    import onnx
    from poem_ros.learn.contract import Contract
    from poem_ros.learn.onnx_actor import _with_metadata, ONNX_FILE
    system = pendulum_system()
    for lie in ({'dt': 0.002}, {'action_low': (-200.0,), 'action_high': (200.0,)},
                {'joints': ('elbow',), 'state_layout': ('elbow.position', 'elbow.velocity'),
                 'actions': ('elbow',)}):
        run = deployable_pendulum_run(tmp_path / f'run{len(list(tmp_path.iterdir()))}',
                                      [-1.0, -0.5])
        model = onnx.load_from_string((run / ONNX_FILE).read_bytes())
        contract = Contract.from_metadata({p.key: p.value for p in model.metadata_props})
        (run / ONNX_FILE).write_bytes(_with_metadata(model, replace(contract,
                                                                    **lie).to_metadata()))
        seal(run)
        with pytest.raises(ActorError, match="contract differs from the run's config.yaml in"):
            load_served_actor(run, system, probes, 'onnxruntime')
