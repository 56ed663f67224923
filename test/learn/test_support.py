"""The support of a run's data: held-out states inside, far ones outside, the file, the watch."""

from __future__ import annotations

import io
from pathlib import Path
import zipfile

import numpy as np
from poem_ros.envs.generators import generate
from poem_ros.errors import RunError
from poem_ros.learn.run_seal import SealedRun, write_gate_states
from poem_ros.learn.support import (build_support, Support, SUPPORT_FILE, support_from_npz,
                                    support_of_run, SupportWatch, write_support)
from poem_ros.settings import load_setup
import pytest

PENDULUM = Path(__file__).resolve().parents[2] / 'config' / 'pendulum.yaml'


@pytest.fixture(scope='module')
def data():
    """Return pendulum random episodes: those fitted (seed 0) and fresh ones (seed 1)."""
    setup = load_setup(PENDULUM)
    return (generate(setup, episodes=20, steps=100, seed=0),
            generate(setup, episodes=20, steps=100, seed=1))


@pytest.fixture(scope='module')
def support(data) -> Support:
    """Return the support of the fitted pendulum data."""
    return build_support(data[0].states, data[0].next_states, (0,), seed=0)


def test_the_fitted_states_and_held_out_ones_are_inside(data) -> None:
    fitted, fresh = data
    x = np.unique(np.concatenate([fitted.states, fitted.next_states]), axis=0)
    half = build_support(fitted.states, fitted.next_states, (0,), seed=0, size=len(x) // 2)
    z = (np.stack([np.cos(x[:, 0]), np.sin(x[:, 0]), x[:, 1]], 1) - half.scale_mean)
    kept = np.isclose(z[:, None, :] / half.scale_std, half.sample[None]).all(-1).any(1)
    held = x[~kept]
    assert len(held) >= 1000 and half.outside(held).mean() <= 0.01
    assert half.outside(fresh.states).mean() <= 0.01
    full = build_support(fitted.states, fitted.next_states, (0,), seed=0)
    assert not full.outside(fitted.states).any() and full.outside(fresh.states).mean() <= 0.01


def test_an_angle_wraps_and_a_far_velocity_is_outside_with_its_axis_named(data, support) -> None:
    fitted, _ = data
    wrapped = fitted.states + np.array([2 * np.pi, 0.0])
    assert support.outside(wrapped).mean() <= 0.01
    span = np.ptp(fitted.states[:, 1])
    far = fitted.states + np.array([0.0, 3 * span])
    assert support.outside(far).all()
    report = support.report(far, ['theta', 'theta_dot'])
    assert report['states'] == len(far) and report['outside'] == len(far)
    assert report['share'] == 1.0 and report['far'] == 0.0
    (axis,) = report['axes']
    assert axis['name'] == 'theta_dot' and axis['above'] == 1.0 and axis['below'] == 0.0
    assert axis['seen_low'] > axis['data_high'] > fitted.states[:, 1].max()
    assert support.outside(np.array([[0.0, np.nan], [np.inf, 0.0]])).all()
    assert support.report(fitted.states[:0], ['theta', 'theta_dot'])['share'] == 0.0


def test_a_state_inside_the_box_but_far_from_the_data_is_outside_by_distance() -> None:
    rng = np.random.default_rng(0)
    ring = rng.normal(size=(4000, 2))
    ring /= np.linalg.norm(ring, axis=1, keepdims=True)  # a circle; its box holds the centre
    sup = build_support(ring, ring, (), seed=0)
    report = sup.report(np.zeros((3, 2)), ['x', 'y'])
    assert report['outside'] == 3 and report['far'] == 1.0 and report['axes'] == []
    assert not sup.outside(ring[:100] * 1.001).any()


def test_write_support_reads_back_the_same(tmp_path: Path, data, support) -> None:
    fitted, fresh = data
    write_support(tmp_path, fitted.states, fitted.next_states, (0,), 0)
    back = support_from_npz((tmp_path / SUPPORT_FILE).read_bytes(), 2, 'support.npz')
    for name in ('low', 'high', 'sample', 'scale_mean', 'scale_std'):
        assert np.array_equal(getattr(back, name), getattr(support, name))
    assert back.radius == support.radius and back.angles == (0,)
    assert np.array_equal(back.outside(fresh.states), support.outside(fresh.states))


def _npz(**arrays) -> bytes:
    """Return the bytes of an .npz holding ``arrays``."""
    buf = io.BytesIO()
    np.savez(buf, **arrays)
    return buf.getvalue()


def _arrays(support: Support) -> dict[str, np.ndarray]:
    """Return a support's arrays as write_support saves them."""
    return {'low': support.low, 'high': support.high, 'sample': support.sample,
            'scale_mean': support.scale_mean, 'scale_std': support.scale_std,
            'radius': np.float64(support.radius), 'angles': np.array([0], dtype=np.int64)}


@pytest.mark.parametrize('change', [
    {'sample': np.array([object()], dtype=object)},
    {'sample': np.zeros((10, 5))},
    {'sample': np.full((10, 3), np.nan)},
    {'sample': np.zeros((10, 3), dtype=np.float32)},
    {'low': np.array([-np.inf, 20.0])},
    {'high': np.array([1.0, 20.0])},
    {'low': np.array([0.0, -1.0])},
    {'radius': np.float64(-1.0)},
    {'scale_std': np.zeros(3)},
    {'angles': np.array([1], dtype=np.int64)},
    {'extra': np.zeros(1)},
])
def test_a_hostile_support_file_is_refused(support: Support, change: dict) -> None:
    with pytest.raises(RunError, match='run_0/support.npz'):
        support_from_npz(_npz(**{**_arrays(support), **change}), 2, 'run_0/support.npz')


def test_a_huge_compressed_or_broken_file_is_refused_before_it_is_read(support: Support) -> None:
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, 'w', zipfile.ZIP_DEFLATED) as z:
        for name, value in _arrays(support).items():
            if name != 'sample':
                z.writestr(f'{name}.npy', _npy(value))
        z.writestr('sample.npy', _big_header())
    with pytest.raises(RunError, match='at most'):
        support_from_npz(buf.getvalue(), 2, 'run_0/support.npz')
    with pytest.raises(RunError, match='cannot be read'):
        support_from_npz(b'not a zip', 2, 'run_0/support.npz')
    with pytest.raises(RunError, match='cut short'):
        cut = _arrays(support)
        raw = _npy(cut['sample'])[:-8]
        buf = io.BytesIO()
        with zipfile.ZipFile(buf, 'w') as z:
            for name, value in cut.items():
                z.writestr(f'{name}.npy', raw if name == 'sample' else _npy(value))
        support_from_npz(buf.getvalue(), 2, 'run_0/support.npz')


def _npy(value: np.ndarray) -> bytes:
    """Return one array as .npy bytes."""
    buf = io.BytesIO()
    np.save(buf, value)
    return buf.getvalue()


def _big_header() -> bytes:
    """Return an .npy header claiming 3 × 10¹¹ float64 entries, and no data."""
    buf = io.BytesIO()
    header = {'descr': '<f8', 'fortran_order': False, 'shape': (10**11, 3)}
    np.lib.format.write_array_header_1_0(buf, header)
    return buf.getvalue()


def test_a_run_without_support_npz_falls_back_to_its_gate_states(tmp_path: Path, data) -> None:
    fitted, fresh = data
    write_gate_states(tmp_path, fitted.states, fitted.next_states, seed=0)
    gate = SealedRun(tmp_path, {}, {'gate_states.npz': (tmp_path / 'gate_states.npz')
                                    .read_bytes()}, False)
    coarse = support_of_run(gate, 2, (0,))
    assert coarse is not None and len(coarse.sample) <= 512
    assert coarse.outside(fresh.states).mean() <= 0.05
    assert support_of_run(SealedRun(tmp_path, {}, {}, False), 2, (0,)) is None
    write_support(tmp_path, fitted.states, fitted.next_states, (0,), 0)
    sealed = SealedRun(tmp_path, {}, {SUPPORT_FILE: (tmp_path / SUPPORT_FILE).read_bytes()},
                       False)
    assert len(support_of_run(sealed, 2, (0,)).sample) == 2020
    with pytest.raises(RunError, match='angles'):
        support_of_run(sealed, 2, ())


def _stream(watch: SupportWatch, times: np.ndarray, outside: np.ndarray) -> list[bool]:
    """Return what the watch says on each state of a stream."""
    return [watch.update(float(t), bool(o)) for t, o in zip(times, outside)]


def test_the_watch_alarms_on_a_window_mostly_outside_only() -> None:
    watch = SupportWatch(1.0, 0.5)
    t = np.arange(17) * 0.125  # 2 s at 8 states/s: 8 states per window
    assert not any(_stream(watch, t, np.arange(17) % 2 == 1))  # half outside: not more than half
    assert watch.share == 0.5
    watch.reset()
    said = _stream(watch, t, np.ones(17, dtype=bool))
    assert said[:8] == [False] * 8 and all(said[8:])  # alarmed once a whole second is outside
    watch.reset()
    bursts = (np.arange(40) % 8) < 3  # 3 of every 8 states outside
    assert not any(_stream(watch, np.arange(40) * 0.125, bursts))
    assert not SupportWatch(0.0, 0.5).update(0.0, True)


def test_a_gap_or_a_stamp_going_back_restarts_the_watch() -> None:
    watch = SupportWatch(1.0, 0.5)
    assert _stream(watch, np.arange(9) * 0.125, np.ones(9, dtype=bool))[-1]
    assert not watch.update(5.0, True)  # 4 s later: a second of states again first
    assert not watch.update(4.0, True)  # back in time
    assert watch.share == 1.0
    watch.reset()
    assert watch.share == 0.0
    with pytest.raises(ValueError):
        SupportWatch(1.0, 2.0)
