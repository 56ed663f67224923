"""
Serve only a graph we know: hostile actor.onnx files with the right hashes are refused unrun.

Each hostile graph (test/hostile_onnx.py) is the run's own exported actor with nodes spliced in
before ``action``, its summary.json resealed (an unsigned run whose hashes an attacker
recomputed).
"""

from __future__ import annotations

from pathlib import Path

from hostile_onnx import hostile, KINDS, spliced
from node_helpers import deployable_pendulum_run, seal
import numpy as np
import onnx
from poem_ros.envs.systems import pendulum_system
from poem_ros.errors import ActorError, RunError
from poem_ros.learn.actor_gate import probe_states
from poem_ros.learn.onnx_actor import ONNX_FILE, OnnxActor
from poem_ros.learn.onnx_graph import ALLOWED_OPS, check_graph, parse_model
from poem_ros.report.fresh_actor import fresh_actor
from poem_ros.served_actor import load_served_actor
from poem_ros.settings import load_setup
import pytest

helper, INT64, DOUBLE = onnx.helper, onnx.TensorProto.INT64, onnx.TensorProto.DOUBLE


@pytest.fixture(scope='module')
def good(tmp_path_factory) -> Path:
    """Return a deployable pendulum run (linear actor, config.yaml, actor.onnx, support)."""
    rng = np.random.default_rng(0)
    return deployable_pendulum_run(tmp_path_factory.mktemp('good') / 'run', [-1.0, -0.5],
                                   rng.uniform([-np.pi, -8.0], [np.pi, 8.0], (300, 2)))


def test_the_exporters_linear_and_mlp_graphs_pass(good: Path, tmp_path: Path) -> None:
    (tmp_path / 'mlp').mkdir()
    mlp = fresh_actor(load_setup(None), tmp_path / 'mlp', seed=0)
    for run in (good, mlp):
        model = parse_model((run / ONNX_FILE).read_bytes(), run)
        assert {n.op_type for n in model.graph.node} <= ALLOWED_OPS
        check_graph(model, run, 2, 1)
        actor = OnnxActor((run / ONNX_FILE).read_bytes(), run)
        x = np.array([[0.3, -0.2]])
        assert np.allclose(actor(x), actor(np.vstack([x, x, -x]))[:1], atol=1e-12)


@pytest.mark.parametrize('kind', KINDS)
def test_a_hostile_graph_with_recomputed_hashes_is_refused_before_it_runs(
        good: Path, tmp_path: Path, kind: str) -> None:
    import shutil
    run = tmp_path / 'run'
    shutil.copytree(good, run)
    nodes, inits = hostile(kind)
    (run / ONNX_FILE).write_bytes(spliced(run, nodes, inits))
    seal(run)
    system = pendulum_system()
    probes = probe_states(*system.state_box())
    with pytest.raises(ActorError, match='not a graph poem_ros exports: refused') as refused:
        load_served_actor(run, system, probes, 'onnxruntime')
    assert '\n' not in str(refused.value) and len(str(refused.value)) <= 300
    assert load_served_actor(run, system, probes, 'torch').backend == 'torch'  # weights: fine


def test_bytes_that_are_not_onnx_or_a_cast_to_int_are_refused(good: Path) -> None:
    data = spliced(good, [helper.make_node('Cast', ['clean'], ['ints'], to=INT64),
                          helper.make_node('Cast', ['ints'], ['action'], to=DOUBLE)], [])
    with pytest.raises(RunError, match='a Cast to element type 7'):
        OnnxActor(data, 'x.onnx')
    with pytest.raises(RunError, match='x.onnx is not an ONNX model'):
        parse_model(b'\xff' * 64, 'x.onnx')


def test_answers_at_batch_1_are_checked_too_where_a_graph_evaded_the_structure(
        good: Path) -> None:
    """The second line of defence: the gate asks one state at a time, as the server does."""
    import onnxruntime
    from poem_ros import served_actor
    session = onnxruntime.InferenceSession(spliced(good, *hostile('plus 2 at batch 1')))

    class Evading:
        """The +2-at-batch-1 graph run straight by onnxruntime, its structure never checked."""

        action_dim = 1

        def __call__(self, states: np.ndarray) -> np.ndarray:
            return session.run(None, {'state': np.ascontiguousarray(states)})[0]

    states = np.random.default_rng(0).uniform([-np.pi, -8.0], [np.pi, 8.0], (40, 2))
    want = 2.0 * np.tanh((states @ np.array([[-1.0], [-0.5]])) / 2.0)
    served_actor._parity(Evading()(states), want, 1e-6, good, 'a batch')  # batched: the weights
    one, seconds = served_actor._one_at_a_time(Evading(), states, good)
    assert seconds.shape == (40,) and np.allclose(one - want, 2.0)
    with pytest.raises(ActorError, match='up to 2 away .* one at a time'):
        served_actor._parity(one, want, 1e-6, good, 'gate states one at a time')
