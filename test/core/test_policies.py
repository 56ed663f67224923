"""
Actors.

Bounds, gain structures, export with a dynamic batch, state round trips, atomic writes.
"""

from __future__ import annotations

import math
import os
from pathlib import Path

from node_helpers import exported
from poem_ros.core.policies import (atomic_write_bytes, build_actor, check_spec_sizes,
                                    export_actor, LinearActor, load_state, MLPActor, save_state)
from poem_ros.core.representation import Standardizer, StateMap
from poem_ros.errors import ConfigError
import pytest
import torch

PENDULUM = StateMap(2, (0,))
SCALE = Standardizer(torch.tensor([0.1, -0.2, 0.5], dtype=torch.float64),
                     torch.tensor([0.7, 0.7, 2.0], dtype=torch.float64))
MLP_SPEC = {'kind': 'mlp', 'state_dim': 2, 'action_dim': 2, 'hidden': [8, 5], 'activation': 'tanh',
            'limit': [2.0, 0.5], 'structure': 'diagonal', 'init_gain': [0.0] * 4}


def _states(n: int, seed: int = 0) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    s = torch.rand(n, 2, dtype=torch.float64, generator=g) * 2 - 1
    return s * torch.tensor([math.pi, 8.0], dtype=torch.float64)


def _mlp(seed: int = 0) -> MLPActor:
    torch.manual_seed(seed)
    return build_actor(MLP_SPEC, PENDULUM, SCALE)


def test_mlp_output_stays_within_its_limit() -> None:
    actor = _mlp()
    with torch.no_grad():
        for p in actor.net.parameters():
            p.mul_(50.0)  # saturate the tanh
        u = actor(_states(500))
    limit = torch.tensor([2.0, 0.5], dtype=torch.float64)
    assert u.shape == (500, 2) and u.dtype == torch.float64
    assert torch.all(u.abs() <= limit)
    # saturated, it reaches the bound on each axis (so the limit really is the per-axis scale)
    assert torch.all(u.abs().max(0).values > 0.99 * limit)


def test_mlp_is_limit_times_tanh_of_the_net_on_standardised_features() -> None:
    actor = _mlp(1)
    s = _states(7)
    with torch.no_grad():
        inner = actor.net(SCALE(PENDULUM.forward(s)))
        torch.testing.assert_close(
            actor(s), torch.tensor([2.0, 0.5], dtype=torch.float64) * torch.tanh(inner)
        )
    unbounded = MLPActor(PENDULUM, SCALE, 2, [4], 'relu', None)
    with torch.no_grad():
        torch.testing.assert_close(unbounded(s), unbounded.net(SCALE(PENDULUM.forward(s))))
    # the angle is periodic in the actor's input: θ and θ + 2π act alike
    shifted = s.clone()
    shifted[:, 0] += 2 * math.pi
    with torch.no_grad():
        torch.testing.assert_close(actor(shifted), actor(s), rtol=1e-12, atol=1e-12)


def test_unknown_activation_is_refused() -> None:
    with pytest.raises(ValueError, match='policy.activation'):
        MLPActor(PENDULUM, SCALE, 1, [4], 'sigmoid', None)


def test_linear_actor_diagonal_and_full() -> None:
    g = torch.tensor([[-1.2, 0.3], [0.4, -1.1]], dtype=torch.float64)
    s = _states(5)
    diag = LinearActor(2, 2, 'diagonal', g, None)
    full = LinearActor(2, 2, 'full', g, None)
    assert diag.gain.shape == (2,) and full.gain.shape == (2, 2)
    torch.testing.assert_close(
        diag.matrix(), torch.diag(torch.tensor([-1.2, -1.1], dtype=torch.float64))
    )
    torch.testing.assert_close(full.matrix(), g)
    with torch.no_grad():
        torch.testing.assert_close(
            diag(s), s * torch.tensor([-1.2, -1.1], dtype=torch.float64), rtol=1e-14, atol=0
        )
        torch.testing.assert_close(full(s), (g @ s.T).T, rtol=1e-14, atol=1e-15)
    # diagonal learns only two numbers: its gradient has no off-diagonal part to move
    diag(s).sum().backward()
    assert diag.gain.grad.shape == (2,)
    # the initial gain is copied, not aliased
    g[0, 0] = 99.0
    assert float(full.matrix().detach()[0, 0]) == -1.2


def test_linear_actor_bound_and_refusals() -> None:
    g = torch.tensor([[3.0, 0.0], [0.0, 3.0]], dtype=torch.float64)
    actor = LinearActor(2, 2, 'diagonal', g, torch.tensor([1.0, 2.0], dtype=torch.float64))
    s = _states(50) * 10
    with torch.no_grad():
        u = actor(s)
        torch.testing.assert_close(
            u,
            torch.tensor([1.0, 2.0], dtype=torch.float64)
            * torch.tanh(3.0 * s / torch.tensor([1.0, 2.0], dtype=torch.float64)),
        )
    assert torch.all(u.abs() <= torch.tensor([1.0, 2.0], dtype=torch.float64))
    with pytest.raises(ValueError, match='diagonal needs'):
        LinearActor(3, 2, 'diagonal', torch.zeros(2, 3, dtype=torch.float64), None)
    with pytest.raises(ValueError, match='gain_structure'):
        LinearActor(2, 2, 'banded', g, None)


def test_export_round_trip_with_dynamic_batch(tmp_path: Path) -> None:
    actor = _mlp(2)
    path = tmp_path / 'actor.pt2'
    export_actor(actor, 2, path)
    assert path.is_file()
    assert [p.name for p in tmp_path.iterdir()] == ['actor.pt2']
    loaded = exported(path)
    for n in (1, 3, 257):
        s = _states(n, seed=n)
        with torch.no_grad():
            want = actor(s)
            got = loaded(s)
        assert got.dtype == torch.float64 and got.shape == (n, 2)
        assert torch.equal(got, want), n


def test_export_of_a_linear_actor(tmp_path: Path) -> None:
    actor = LinearActor(
        2,
        2,
        'full',
        torch.tensor([[-1.0, 0.5], [0.2, -0.3]], dtype=torch.float64),
        torch.tensor([2.0, 2.0], dtype=torch.float64),
    )
    export_actor(actor, 2, tmp_path / 'lin.pt2')
    loaded = exported(tmp_path / 'lin.pt2')
    s = _states(4)
    with torch.no_grad():
        assert torch.equal(loaded(s), actor(s))


def test_save_and_load_state_round_trip(tmp_path: Path) -> None:
    actor = _mlp(3)
    save_state(actor, MLP_SPEC, PENDULUM, SCALE, tmp_path / 'actor.state.pt')
    back, spec = load_state(tmp_path / 'actor.state.pt')
    assert spec == MLP_SPEC
    assert isinstance(back, MLPActor) and back.state_map == PENDULUM
    s = _states(20)
    with torch.no_grad():
        assert torch.equal(back(s), actor(s))
    for key, value in actor.state_dict().items():
        assert torch.equal(back.state_dict()[key], value), key

    lin_spec = {
        'kind': 'linear',
        'state_dim': 2,
        'action_dim': 2,
        'hidden': [],
        'activation': 'relu',
        'limit': None,
        'structure': 'diagonal',
        'init_gain': [-1.2, 0.0, 0.0, -1.1],
    }
    lin = build_actor(lin_spec, StateMap(2), SCALE)
    with torch.no_grad():
        lin.gain.copy_(
            torch.tensor([-0.4, -0.9], dtype=torch.float64)
        )  # trained away from init_gain
    save_state(lin, lin_spec, StateMap(2), SCALE, tmp_path / 'lin.state.pt')
    back_lin, _ = load_state(tmp_path / 'lin.state.pt')
    torch.testing.assert_close(
        back_lin.matrix(),
        torch.diag(torch.tensor([-0.4, -0.9], dtype=torch.float64)),
        rtol=0,
        atol=0,
    )


def test_build_actor_refuses_an_unknown_kind() -> None:
    with pytest.raises(ValueError, match='policy.kind'):
        build_actor({**MLP_SPEC, 'kind': 'rbf'}, PENDULUM, SCALE)


def test_atomic_write_replaces_content_and_leaves_no_temp_files(tmp_path: Path) -> None:
    target = tmp_path / 'blob.bin'
    atomic_write_bytes(target, b'first version, rather long')
    assert target.read_bytes() == b'first version, rather long'
    atomic_write_bytes(target, b'second')
    assert target.read_bytes() == b'second'
    assert sorted(os.listdir(tmp_path)) == ['blob.bin']


def test_atomic_write_failure_keeps_the_old_file(tmp_path: Path) -> None:
    target = tmp_path / 'blob.bin'
    atomic_write_bytes(target, b'good')
    with pytest.raises(TypeError):
        atomic_write_bytes(target, 'not bytes')  # type: ignore[arg-type]
    assert target.read_bytes() == b'good'
    assert sorted(os.listdir(tmp_path)) == ['blob.bin']


@pytest.mark.parametrize('dropped', [[5], [0, 0], [True], ['0'], [0, 1]])
def test_a_state_map_dropping_what_the_state_has_not_is_refused(dropped) -> None:
    spec = {'kind': 'mlp', 'state_dim': 2, 'action_dim': 1, 'hidden': [4]}
    check_spec_sizes(spec, {'state_dim': 2, 'angles': [1], 'dropped': [0]})
    with pytest.raises(ConfigError, match='does not fit its spec'):
        check_spec_sizes(spec, {'state_dim': 2, 'angles': [], 'dropped': dropped})
