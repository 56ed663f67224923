"""The command limits: rate per actuator from stamps or dt, soft position limits, the counters."""

from __future__ import annotations

import numpy as np
from poem_ros.errors import ConfigError
from poem_ros.learn.command_limits import CommandLimits, limits_of, positions_of
from poem_ros.settings import load_setup
import pytest


def _limits(**over) -> CommandLimits:
    """Return limits with one actuator, 10 units/s, dt 0.05 s, no soft limits unless given."""
    args = {'max_rate': np.array([10.0]), 'position_low': None, 'position_high': None,
            'margin': 0.05, 'kind': 'effort', 'dt': 0.05}
    args.update(over)
    return CommandLimits(**args)


def test_a_step_is_spread_at_the_rate_and_the_first_command_passes() -> None:
    lim = _limits()
    sent = [lim.apply(np.array([-2.0]), None, None)[0]]
    sent += [lim.apply(np.array([2.0]), None, None)[0] for _ in range(9)]
    assert sent == pytest.approx([-2.0, -1.5, -1.0, -0.5, 0.0, 0.5, 1.0, 1.5, 2.0, 2.0])
    assert lim.rate_limited == 7 and lim.soft_limited == 0


def test_stamps_set_the_elapsed_time_and_gaps_fall_back_to_dt() -> None:
    lim = _limits()
    lim.apply(np.array([0.0]), None, 10.0)
    assert lim.apply(np.array([5.0]), None, 10.2)[0] == pytest.approx(2.0)  # 0.2 s: 2 units
    assert lim.apply(np.array([5.0]), None, 10.2)[0] == pytest.approx(2.0)  # a repeat: held
    assert lim.apply(np.array([5.0]), None, 9.0)[0] == pytest.approx(2.0)  # back in time: held
    assert lim.apply(np.array([5.0]), None, 30.0)[0] == pytest.approx(2.5)  # a gap over 1 s: dt
    assert lim.apply(np.array([5.0]), None, None)[0] == pytest.approx(3.0)  # no stamp: dt
    assert lim.apply(np.array([5.0]), None, 30.0)[0] == pytest.approx(3.5)  # no previous stamp


def test_every_state_twice_under_one_stamp_moves_at_the_rate_not_twice_it() -> None:
    lim = _limits(max_rate=np.array([1.0]), dt=0.05)
    lim.apply(np.array([0.0]), None, 0.0)
    t = np.repeat(np.arange(1, 21) * 0.05, 2)  # 20 Hz, each state sent twice with its stamp
    sent = [lim.apply(np.array([2.0]), None, float(x))[0] for x in t]
    assert sent[-1] == pytest.approx(1.0)  # 1 s at 1 N·m/s: 1.0, not the 2.0 duplicates gave


def test_reset_forgets_the_previous_command() -> None:
    lim = _limits()
    lim.apply(np.array([-2.0]), None, None)
    lim.reset()
    assert lim.apply(np.array([2.0]), None, None)[0] == 2.0 and lim.rate_limited == 0


def test_rates_are_per_actuator_and_nothing_non_finite_is_sent() -> None:
    lim = _limits(max_rate=np.array([10.0, np.inf]))
    lim.apply(np.array([0.0, 0.0]), None, None)
    assert lim.apply(np.array([3.0, 3.0]), None, None) == pytest.approx([0.5, 3.0])
    assert lim.apply(np.array([np.nan, np.inf]), None, None) == pytest.approx([0.5, 3.0])


def _soft(kind: str) -> CommandLimits:
    """Return soft limits [-1, 1] on two joints, margin 0.1, without a rate limit."""
    return _limits(max_rate=None, position_low=np.array([-1.0, -1.0]),
                   position_high=np.array([1.0, 1.0]), margin=0.1, kind=kind)


def test_an_effort_pushing_past_a_limit_is_cut_and_one_pulling_back_passes() -> None:
    lim = _soft('effort')
    near_top = np.array([0.95, 0.0])
    assert list(lim.apply(np.array([2.0, 2.0]), near_top, None)) == [0.0, 2.0]
    assert list(lim.apply(np.array([-2.0, -2.0]), near_top, None)) == [-2.0, -2.0]
    near_bottom = np.array([0.0, -0.9])
    assert list(lim.apply(np.array([-1.0, -1.0]), near_bottom, None)) == [-1.0, 0.0]
    assert list(lim.apply(np.array([1.0, 1.0]), np.zeros(2), None)) == [1.0, 1.0]
    assert list(lim.apply(np.array([1.0, 1.0]), np.array([np.nan, 0.0]), None)) == [0.0, 1.0]
    assert lim.soft_limited == 3 and lim.rate_limited == 0


def test_position_targets_are_clamped_inside_the_margins() -> None:
    lim = _soft('position')
    assert lim.apply(np.array([2.0, -0.5]), None, None) == pytest.approx([0.9, -0.5])
    assert lim.apply(np.array([-3.0, 0.0]), np.zeros(2), None) == pytest.approx([-0.9, 0.0])
    assert lim.soft_limited == 2


def test_the_soft_limit_holds_after_the_rate_limit_and_the_sent_command_is_remembered() -> None:
    lim = _limits(max_rate=np.array([2.0]), position_low=np.array([-1.0]),
                  position_high=np.array([1.0]), margin=0.1, kind='position')
    lim.apply(np.array([0.85]), None, None)
    assert lim.apply(np.array([5.0]), None, None)[0] == pytest.approx(0.9)  # 0.95 by the rate
    assert lim.rate_limited == 1 and lim.soft_limited == 1
    assert lim.apply(np.array([-5.0]), None, None)[0] == pytest.approx(0.8)  # from 0.9 sent


def test_positions_are_read_from_the_position_field() -> None:
    state = np.array([0.1, 0.2, 1.0, 2.0])
    assert list(positions_of(state, ('position', 'velocity'), 2)) == [0.1, 0.2]
    assert list(positions_of(state, ('velocity', 'position'), 2)) == [1.0, 2.0]


def test_limits_of_reads_the_config() -> None:
    setup = load_setup('config/robot.yaml', overrides={
        'system': {'position_low': [-2.0, -1.0], 'position_high': [2.0, 1.0]},
        'policy_server': {'max_rate': [4.0], 'position_margin': 0.2, 'command_kind': 'position'},
    })
    lim = limits_of(setup)
    assert list(lim.max_rate) == [4.0, 4.0] and list(lim.position_high) == [2.0, 1.0]
    assert lim.margin == 0.2 and lim.kind == 'position' and lim.dt == 0.05
    plain = limits_of(load_setup('config/pendulum.yaml'))
    assert plain.max_rate is None and plain.position_low is None and plain.kind == 'effort'
    mixed = limits_of(load_setup(None, overrides={'policy_server': {'max_rate': [0.0]}}))
    assert mixed.max_rate is None


@pytest.mark.parametrize('over, key', [
    ({'policy_server': {'max_rate': [1.0, 2.0, 3.0]}}, 'policy_server.max_rate'),
    ({'policy_server': {'max_rate': [-1.0]}}, 'policy_server.max_rate'),
    ({'policy_server': {'max_rate': [float('inf')]}}, 'policy_server.max_rate'),
    ({'policy_server': {'position_margin': -0.1}}, 'policy_server.position_margin'),
    ({'policy_server': {'command_kind': 'velocity'}}, 'policy_server.command_kind'),
    ({'policy_server': {'max_unsupported_s': 1e9}}, 'policy_server.max_unsupported_s'),
    ({'policy_server': {'max_unsupported_share': 1.5}}, 'policy_server.max_unsupported_share'),
    ({'system': {'position_low': [-1.0], 'position_high': [1.0]}}, 'system.position_low'),
    ({'system': {'position_low': [-1.0, -1.0]}}, 'system.position_high'),
    ({'system': {'position_low': [1.0, -1.0], 'position_high': [1.0, 1.0]}},
     'system.position_low'),
    ({'system': {'position_low': [-1.0, -1.0], 'position_high': [1.0, 1.0]},
      'policy_server': {'position_margin': 1.0}}, 'policy_server.position_margin'),
    ({'system': {'position_low': [float('nan'), -1.0], 'position_high': [1.0, 1.0]}},
     'system.position_low'),
    ({'system': {'position_low': [-1.0, -1.0], 'position_high': [1.0, 1.0],
                 'action_low': [-1.0], 'action_high': [1.0],
                 'reward_action_weights': [0.001]}}, 'one actuator per joint'),
])
def test_the_new_keys_are_checked(over: dict, key: str) -> None:
    with pytest.raises(ConfigError, match=key.replace('.', r'\.')):
        load_setup('config/robot.yaml', overrides=over)


def test_a_pendulum_takes_one_soft_limit_per_joint() -> None:
    over = {'system': {'position_low': [-3.0], 'position_high': [3.0]}}
    assert limits_of(load_setup(None, overrides=over)).position_low.shape == (1,)
    with pytest.raises(ConfigError, match='one number per joint of the state'):
        load_setup(None, overrides={'system': {'position_low': [-3.0, -3.0],
                                               'position_high': [3.0, 3.0]}})
