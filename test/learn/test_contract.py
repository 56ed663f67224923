"""The deployment contract: built from a config, carried as metadata, refused when it lies."""

from __future__ import annotations

import json
import math

from poem_ros.bags.layout import state_spec
from poem_ros.envs.systems import make_system
from poem_ros.errors import RunError
from poem_ros.learn.contract import (Contract, CONTRACT_KEY, contract_of, CONTRACT_VERSION,
                                     state_names)
from poem_ros.settings import load_setup, packaged_config
import pytest

SHA = 'ab' * 32
FILES = {'config.yaml': SHA, 'actor.state.pt': 'cd' * 32}


def _edited(meta: dict[str, str], **changes: object) -> dict[str, str]:
    """Return ``meta`` with fields of its JSON contract changed (plain keys left as they were)."""
    tree = json.loads(meta[CONTRACT_KEY])
    tree.update(changes)
    return {**meta, CONTRACT_KEY: json.dumps(tree)}


def test_the_pendulum_contract_names_its_joint_fields_and_box() -> None:
    c = contract_of(load_setup(packaged_config('pendulum.yaml')), FILES)
    assert c.joints == ('pendulum_joint',) and c.state_fields == ('position', 'velocity')
    assert c.state_layout == ('pendulum_joint.position', 'pendulum_joint.velocity')
    assert c.angles == (0,) and c.actions == ('pendulum_joint',)
    assert c.action_low == (-2.0,) and c.action_high == (2.0,)
    assert c.dt == 0.05 and c.config_sha256 == SHA and c.files == FILES
    assert (c.state_dim, c.action_dim, c.dtype) == (2, 1, 'float64')


def test_a_two_joint_robot_lays_out_fields_outer_joints_inner() -> None:
    cfg = load_setup(packaged_config('robot.yaml'))
    c = contract_of(cfg, {})
    assert c.state_layout == ('joint_1.position', 'joint_2.position', 'joint_1.velocity',
                              'joint_2.velocity')
    assert list(c.state_layout) == state_names(state_spec(cfg))
    assert c.actions == ('joint_1', 'joint_2') and c.angles == ()
    assert c.config_sha256 == '' and c.files == {}  # a run without config.yaml


def test_actuators_that_are_not_one_per_joint_carry_the_models_names() -> None:
    c = contract_of(load_setup(packaged_config('inverted_double_pendulum.yaml')), FILES)
    assert c.joints == ('slider', 'hinge', 'hinge2') and c.angles == (1, 2)
    assert c.actions == ('slide',)   # the MJCF's <motor name="slide">, not actuator_0
    unnamed = make_system(load_setup(packaged_config('lqr.yaml')))   # no model names them
    assert unnamed.action_names == ('actuator_0', 'actuator_1')


def test_metadata_round_trips_and_carries_plain_keys() -> None:
    c = contract_of(load_setup(packaged_config('robot.yaml')), FILES)
    meta = c.to_metadata()
    assert all(isinstance(k, str) and isinstance(v, str) for k, v in meta.items())
    assert meta['joints'] == 'joint_1,joint_2' and meta['dt'] == '0.05'
    assert meta['action_low'] == '-1.0,-1.0' and meta['action_high'] == '1.0,1.0'
    assert (meta['input'], meta['output'], meta['dtype']) == ('state', 'action', 'float64')
    assert meta['contract_version'] == str(CONTRACT_VERSION) and meta['config_sha256'] == SHA
    assert meta['state_layout'].split(',') == list(c.state_layout)
    assert Contract.from_metadata(meta) == c


def test_an_unbounded_box_is_null_in_the_json_and_inf_in_the_plain_keys() -> None:
    c = contract_of(load_setup(packaged_config('lqr.yaml')), FILES)
    meta = c.to_metadata()
    assert json.loads(meta[CONTRACT_KEY])['action_low'] == [None, None]
    assert meta['action_low'] == '-inf,-inf' and meta['action_high'] == 'inf,inf'
    back = Contract.from_metadata(meta)
    assert back == c and back.action_high == (math.inf, math.inf)


@pytest.fixture
def meta() -> dict[str, str]:
    """Return the pendulum contract's metadata."""
    return contract_of(load_setup(packaged_config('pendulum.yaml')), FILES).to_metadata()


@pytest.mark.parametrize('change, words', [
    ({'dt': float('nan')}, 'not JSON'),
    ({'dt': 0.0}, 'dt'),
    ({'dt': '0.05'}, 'dt'),
    ({'dt': True}, 'dt'),
    ({'state_layout': ['pendulum_joint.position']}, 'state_layout'),
    ({'action_high': [2.0, 2.0]}, 'action_high'),
    ({'actions': ['a', 'b']}, 'action_low'),
    ({'angles': [2]}, 'angles'),
    ({'angles': [[0]]}, 'angles'),
    ({'joints': ['a,b']}, 'joints'),
    ({'joints': ['j' * 129]}, 'joints'),
    ({'joints': ['j'] * 4097}, 'joints'),
    ({'state_fields': ['torque']}, 'state_fields'),
    ({'config_sha256': 'AB' * 32}, 'config_sha256'),
    ({'files': {'actor.state.pt': 'x'}}, 'actor.state.pt'),
    ({'files': {'../x': SHA}}, 'files'),
    ({'dtype': 'float32'}, 'dtype'),
    ({'version': 2}, 'version'),
    ({'extra': 1}, 'unknown keys'),
    ({'action_low': [3.0]}, 'below'),
])
def test_a_contract_that_lies_is_refused_naming_the_field(
    meta: dict[str, str], change: dict[str, object], words: str
) -> None:
    with pytest.raises(RunError, match=words):
        Contract.from_metadata(_edited(meta, **change))


def test_metadata_without_a_contract_or_with_broken_json_is_refused(meta) -> None:
    with pytest.raises(RunError, match=CONTRACT_KEY):
        Contract.from_metadata({k: v for k, v in meta.items() if k != CONTRACT_KEY})
    with pytest.raises(RunError, match='not JSON'):
        Contract.from_metadata({**meta, CONTRACT_KEY: '{"joints": ['})
    with pytest.raises(RunError, match='not an object'):
        Contract.from_metadata({**meta, CONTRACT_KEY: '[1, 2]'})
    tree = json.loads(meta[CONTRACT_KEY])
    del tree['dt']
    with pytest.raises(RunError, match="lacks \\['dt'\\]"):
        Contract.from_metadata({**meta, CONTRACT_KEY: json.dumps(tree)})
    with pytest.raises(RunError, match='larger than'):
        Contract.from_metadata({**meta, CONTRACT_KEY: ' ' * (1 << 20) + meta[CONTRACT_KEY]})


def test_plain_keys_must_say_what_the_json_says(meta) -> None:
    with pytest.raises(RunError, match="'dt'"):
        Contract.from_metadata({**meta, 'dt': '0.01'})
    with pytest.raises(RunError, match="'joints'"):
        Contract.from_metadata({k: v for k, v in meta.items() if k != 'joints'})
