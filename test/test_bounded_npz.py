"""
The one bounded reader of a run's .npz files: headers before data, no pickles, a bomb cap.

Garbage after a zip magic, a header claiming (10¹², 2), a deflate bomb, an object array and
unexpected members each end in one RunError naming the file, and so does the gate_states.npz of a
run the policy server, deploy-check and the shadow check load.
"""

from __future__ import annotations

import io
import zipfile

import numpy as np
from poem_ros.bounded_npz import MAX_RATIO, read_npz
from poem_ros.errors import RunError
import pytest

ARRAYS = {'states': np.float64, 'next_states': np.float64}


def _npz(**arrays) -> bytes:
    """Return the bytes of np.savez of ``arrays``."""
    buf = io.BytesIO()
    np.savez(buf, **arrays)
    return buf.getvalue()


def _member_npz(name: str, payload: bytes, compress: int = zipfile.ZIP_STORED,
                other: bytes | None = None) -> bytes:
    """Return a zip holding ``payload`` as ``name`` (and a valid next_states beside it)."""
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, 'w', compress) as z:
        z.writestr(name, payload)
        if other is not None:
            z.writestr('next_states.npy', other)
    return buf.getvalue()


def test_a_good_file_is_read_exactly() -> None:
    x = np.arange(12.0).reshape(6, 2)
    got = read_npz(_npz(states=x, next_states=x + 1), 'g.npz', ARRAYS, 100)
    assert np.array_equal(got['states'], x) and np.array_equal(got['next_states'], x + 1)


def _one_line(data: bytes, match: str) -> None:
    """Assert that reading ``data`` is one RunError naming the file, matching ``match``."""
    with pytest.raises(RunError, match=match) as refused:
        read_npz(data, 'run/gate_states.npz', ARRAYS, 4096)
    text = str(refused.value)
    assert text.startswith('run/gate_states.npz') and '\n' not in text and len(text) < 400


def test_garbage_after_a_zip_magic_is_one_line() -> None:
    _one_line(b'PK\x03\x04' + bytes(range(256)) * 4, 'cannot be read')


def test_a_header_claiming_a_trillion_rows_is_refused_before_allocating() -> None:
    good = io.BytesIO()
    np.save(good, np.zeros((1, 2)))
    huge = io.BytesIO()
    np.lib.format.write_array_header_1_0(huge, {'descr': '<f8', 'fortran_order': False,
                                                'shape': (10 ** 12, 2)})
    data = _member_npz('states.npy', huge.getvalue(), other=good.getvalue())
    _one_line(data, r'states is float64 of shape \(1000000000000, 2\)')


def test_a_deflate_bomb_is_refused_by_its_declared_sizes() -> None:
    zeros = io.BytesIO()
    np.save(zeros, np.zeros((1 << 20, 2)))  # 16 MB of zeros: about 16 kB deflated
    good = io.BytesIO()
    np.save(good, np.zeros((1, 2)))
    data = _member_npz('states.npy', zeros.getvalue(), zipfile.ZIP_DEFLATED, good.getvalue())
    assert len(data) * MAX_RATIO < len(zeros.getvalue())
    _one_line(data, 'declares .* bytes|compression bomb')
    with pytest.raises(RunError, match='compression bomb'):
        read_npz(data, 'run/gate_states.npz', ARRAYS, 1 << 22)  # even where the size would fit


def test_object_arrays_other_members_and_short_data_are_refused() -> None:
    obj = io.BytesIO()
    np.save(obj, np.array([{'a': 1}], dtype=object), allow_pickle=True)
    good = io.BytesIO()
    np.save(good, np.zeros((2, 2)))
    _one_line(_member_npz('states.npy', obj.getvalue(), other=good.getvalue()),
              'states is object')
    _one_line(_npz(states=np.zeros((2, 2)), extra=np.zeros(2)), 'not the arrays')
    _one_line(_member_npz('states.npy', good.getvalue()[:-8], other=good.getvalue()),
              'cut short')
    _one_line(_npz(states=np.zeros((2, 2), np.float32), next_states=np.zeros((2, 2))),
              'states is float32')


def test_a_runs_hostile_gate_states_are_one_refusal_of_the_run(tmp_path) -> None:
    from node_helpers import deployable_pendulum_run, seal
    from poem_ros.envs.systems import pendulum_system
    from poem_ros.errors import ActorError
    from poem_ros.learn.actor_gate import probe_states
    from poem_ros.served_actor import load_served_actor
    run = deployable_pendulum_run(tmp_path / 'run', [-1.0, -0.5])
    (run / 'gate_states.npz').write_bytes(b'PK\x03\x04' + b'\x00' * 200)
    seal(run)
    system = pendulum_system()
    with pytest.raises(ActorError, match='gate_states.npz cannot be read'):
        load_served_actor(run, system, probe_states(*system.state_box()),
                          'onnxruntime')
