"""
Every run's actor.onnx: exported from actor.state.pt with its contract, equal to torch, optional.

The linear and MLP actors of POEM and NOPG and d3rlpy's greedy actors; a failure is one line and
no file; an ONNX model that is not ours is refused.
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path
import sys

from node_helpers import linear_pendulum_run, seal
import numpy as np
from poem_ros.atomic import atomic_write_text
from poem_ros.envs.systems import make_system
from poem_ros.errors import RunError
from poem_ros.learn import onnx_actor
from poem_ros.learn.actor_gate import probe_states, rebuild_actor
from poem_ros.learn.contract import CONTRACT_KEY, contract_of
from poem_ros.learn.onnx_actor import export_onnx, ONNX_FILE, OnnxActor, PARITY_TOL
from poem_ros.learn.run_seal import read_sealed_run, write_gate_states
from poem_ros.report.fresh_actor import fresh_actor
from poem_ros.schema import dump_config
from poem_ros.settings import load_setup, packaged_config
import pytest
import torch


@pytest.fixture(scope='module')
def cfg():
    """Return the shipped pendulum config (one thread: the machine is shared)."""
    torch.set_num_threads(1)
    return load_setup(packaged_config('pendulum.yaml'))


def _sha(path: Path) -> str:
    """Return a file's SHA-256."""
    return hashlib.sha256(path.read_bytes()).hexdigest()


def _torch_vs_onnx(run: Path, cfg) -> tuple[np.ndarray, np.ndarray]:
    """Return the served torch actor's and actor.onnx's answers on the run's probe states."""
    states = probe_states(*make_system(cfg).state_box())
    module = rebuild_actor((run / 'actor.state.pt').read_bytes())
    with torch.no_grad():
        want = module(torch.as_tensor(states)).numpy()
    return want, OnnxActor((run / ONNX_FILE).read_bytes(), run / ONNX_FILE)(states)


def test_a_linear_run_gets_an_onnx_actor_with_its_contract(tmp_path: Path, cfg) -> None:
    run = linear_pendulum_run(tmp_path / 'run', [-1.0, -0.5])
    atomic_write_text(run / 'config.yaml', dump_config(cfg))
    rng = np.random.default_rng(0)
    write_gate_states(run, rng.normal(size=(50, 2)), rng.normal(size=(50, 2)), seed=0)
    said: list[str] = []
    assert export_onnx(run, cfg, said.append) and said == []
    want, got = _torch_vs_onnx(run, cfg)
    assert got.dtype == np.float64 and got.shape == want.shape == (121, 1)
    assert np.max(np.abs(got - want)) <= PARITY_TOL
    actor = OnnxActor((run / ONNX_FILE).read_bytes(), 'actor.onnx')
    c = actor.contract
    assert (actor.state_dim, actor.action_dim) == (2, 1)
    assert c.joints == ('pendulum_joint',) and c.dt == 0.05 and c.actions == ('pendulum_joint',)
    assert c.files['actor.state.pt'] == _sha(run / 'actor.state.pt')
    assert c.files['actor.pt2'] == _sha(run / 'actor.pt2')
    assert c.config_sha256 == c.files['config.yaml'] == _sha(run / 'config.yaml')
    assert c == contract_of(cfg, c.files)
    assert actor(np.zeros((1, 2))).shape == (1, 1)


def test_the_bench_actor_is_an_mlp_with_onnx_config_and_seal(tmp_path: Path, cfg) -> None:
    run = fresh_actor(cfg, tmp_path, seed=0)
    want, got = _torch_vs_onnx(run, cfg)
    assert np.max(np.abs(got - want)) <= PARITY_TOL and np.ptp(want) > 0
    files = read_sealed_run(run).summary['files']
    assert {'config.yaml', 'actor.state.pt', 'actor.pt2', ONNX_FILE} <= set(files)
    assert files[ONNX_FILE] == _sha(run / ONNX_FILE)
    assert OnnxActor((run / ONNX_FILE).read_bytes(), run).contract.config_sha256 == files[
        'config.yaml']


def test_a_d3rlpy_greedy_actor_exports_too(tmp_path: Path, cfg) -> None:
    pytest.importorskip('d3rlpy')
    from poem_ros.baselines import offline_rl as orl  # d3rlpy: optional
    from poem_ros.learn.objective import state_map_of  # beside it, for the state map
    sm = state_map_of(cfg)
    low, high = np.array([-2.0]), np.array([2.0])
    algo = orl.make_algorithm('td3bc', low, high)
    algo.create_impl((sm.model_dim,), 1)
    run = tmp_path / 'run'
    run.mkdir()
    orl.save_greedy_state(orl.greedy_actor(algo, sm, low, high), 'td3bc', sm.model_dim,
                          run / 'actor.state.pt')
    said: list[str] = []
    assert export_onnx(run, cfg, said.append), said
    want, got = _torch_vs_onnx(run, cfg)
    assert np.max(np.abs(got - want)) <= onnx_actor.PARITY_TOL_FLOAT32 * 3
    assert OnnxActor((run / ONNX_FILE).read_bytes(), run).contract.config_sha256 == ''


def _one_failure(run: Path, cfg) -> str:
    """Export, expecting failure: return the one line said; no actor.onnx left."""
    said: list[str] = []
    assert not export_onnx(run, cfg, said.append)
    assert len(said) == 1 and said[0].startswith('actor.onnx not written: ')
    assert '\n' not in said[0] and len(said[0]) <= 330
    assert not (run / ONNX_FILE).exists() and not list(run.glob('.actor.onnx.*'))
    return said[0]


def test_a_failed_export_is_one_line_and_no_file(tmp_path: Path, cfg, monkeypatch) -> None:
    run = linear_pendulum_run(tmp_path / 'run', [-1.0, -0.5])
    (run / ONNX_FILE).write_bytes(b'left from an earlier attempt')

    def refuse(*args, **kwargs):
        """Fail as an exporter that cannot translate an operator does."""
        raise RuntimeError('cannot export aten::weird\n' + 'x' * 1000)
    with monkeypatch.context() as m:
        m.setattr(torch.onnx, 'export', refuse)
        assert 'RuntimeError: cannot export aten::weird x' in _one_failure(run, cfg)
    with monkeypatch.context() as m:
        m.setattr(onnx_actor, 'PARITY_TOL', -1.0)
        assert 'differs from the torch actor' in _one_failure(run, cfg)
    with monkeypatch.context() as m:
        m.setitem(sys.modules, 'onnxscript', None)  # as if the extra were not installed
        assert 'needs onnxscript: pip install "poem_ros[onnx]"' in _one_failure(run, cfg)
    (run / 'actor.state.pt').write_bytes(b'not torch')
    _one_failure(run, cfg)
    seal(run)
    assert ONNX_FILE not in json.loads((run / 'summary.json').read_text())['files']


def _model(elem: int, metadata: dict[str, str] | None) -> bytes:
    """Return an ONNX model action = state @ w of element type ``elem``, with ``metadata``."""
    import onnx  # optional: only the tests that build models by hand need it
    from onnx import helper, numpy_helper
    dtype = onnx.helper.tensor_dtype_to_np_dtype(elem)
    graph = helper.make_graph(
        [helper.make_node('MatMul', ['state', 'w'], ['action'])], 'g',
        [helper.make_tensor_value_info('state', elem, ['batch', 2])],
        [helper.make_tensor_value_info('action', elem, ['batch', 1])],
        [numpy_helper.from_array(np.ones((2, 1), dtype), 'w')],
    )
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid('', 17)])
    if metadata is not None:
        helper.set_model_props(model, metadata)
    return model.SerializeToString()


def test_onnx_that_is_not_a_poem_actor_is_refused(cfg) -> None:
    import onnx  # optional: the element types
    meta = contract_of(cfg, {}).to_metadata()
    ok = OnnxActor(_model(onnx.TensorProto.DOUBLE, meta), 'x.onnx')
    assert ok(np.array([[1.0, 2.0]])).tolist() == [[3.0]]
    with pytest.raises(RunError, match='x.onnx is not an ONNX model'):
        OnnxActor(b'not onnx at all', 'x.onnx')
    with pytest.MonkeyPatch.context() as m:
        m.setitem(sys.modules, 'onnxruntime', None)  # as if the extra were not installed
        with pytest.raises(RunError, match='x.onnx: running actor.onnx needs onnxruntime'):
            OnnxActor(b'', 'x.onnx')
    with pytest.raises(RunError, match='x.onnx: state is not float64 of shape \\[batch, 2\\]'):
        OnnxActor(_model(onnx.TensorProto.FLOAT, meta), 'x.onnx')
    with pytest.raises(RunError, match=f'x.onnx: .*no {CONTRACT_KEY}'):
        OnnxActor(_model(onnx.TensorProto.DOUBLE, None), 'x.onnx')
    wrong = contract_of(load_setup(packaged_config('robot.yaml')), {}).to_metadata()
    with pytest.raises(RunError, match='shape \\[batch, 4\\]'):
        OnnxActor(_model(onnx.TensorProto.DOUBLE, wrong), 'x.onnx')
