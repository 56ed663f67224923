"""
The deploy check's findings without ROS: each mismatch named, each match passed.

Rate against system.dt, joint order, logged commands against the action box, support, parity,
the ONNX contract, and the offline commands through the server's limits.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from poem_ros.bags.layout import StateSpec
from poem_ros.bags.reader import StateLog
from poem_ros.bags.streams import Rows, StateStream, Stream
from poem_ros.envs.systems import make_system
from poem_ros.learn.command_limits import limits_of
from poem_ros.learn.contract import contract_of
from poem_ros.learn.support import build_support
from poem_ros.report import deploy_check as dc
from poem_ros.settings import load_setup
import pytest

PEND = StateSpec(joints=('pendulum_joint',), fields=('position', 'velocity'), action_dim=1)
ARM = StateSpec(joints=('shoulder', 'elbow'), fields=('position', 'velocity'), action_dim=2)


def _log(names: tuple[str, ...] = ('pendulum_joint',), commands: np.ndarray | None = None,
         n: int = 50, period_ns: int = 50_000_000) -> StateLog:
    """Return a StateLog of ``n`` states every ``period_ns``, named ``names``."""
    times = np.arange(n, dtype=np.int64) * period_ns + 1
    states = StateStream(stamps=times, times=times, states=np.zeros((n, 2 * len(names))),
                         efforts=Rows(np.zeros((n, 0)), np.zeros(n, np.int64)),
                         defects=[''] * n)
    cmd = None if commands is None else Stream(
        times[:len(commands)], Rows(commands, np.full(len(commands), commands.shape[1])))
    return StateLog(Path('bag'), states, cmd, {names: n}, [])


def test_a_bag_at_the_learned_rate_passes_and_one_at_another_rate_is_named() -> None:
    cfg = load_setup(None)
    ok = dc.check_rate(np.arange(20) * 50_000_000, cfg)
    assert ok.ok and '20 Hz' in ok.detail
    fast = dc.check_rate(np.arange(20) * 4_000_000, cfg)
    assert not fast.ok and fast.check == 'rate' and '250 Hz' in fast.detail
    assert 'policy_server.rate_hz 20' in fast.detail and 'data.rate_hz' in fast.detail
    served = cfg.override({'policy_server': {'rate_hz': 20.0}})
    assert dc.check_rate(np.arange(20) * 4_000_000, served).ok
    slow = dc.check_rate(np.arange(20) * 100_000_000, served)
    assert not slow.ok and '10 Hz' in slow.detail


def test_joints_in_another_order_or_missing_are_named() -> None:
    assert dc.check_joints(_log(('shoulder', 'elbow')), ARM).ok
    assert dc.check_joints(_log(('gripper', 'shoulder', 'elbow')), ARM).ok
    swapped = dc.check_joints(_log(('elbow', 'shoulder')), ARM)
    assert not swapped.ok and 'joint order' in swapped.detail
    assert "['elbow', 'shoulder']" in swapped.detail
    missing = dc.check_joints(_log(('shoulder', 'wrist')), ARM)
    assert not missing.ok and "['elbow']" in missing.detail


def test_logged_commands_beyond_the_action_box_are_another_scale() -> None:
    system = make_system(load_setup(None))
    inside = _log(commands=np.array([[-2.0], [1.5], [2.0]]))
    assert dc.check_logged_commands(inside, system, ['u']).ok
    scaled = _log(commands=np.array([[-20.0], [15.0]]))
    found = dc.check_logged_commands(scaled, system, ['u'])
    assert not found.ok and '-20 … 15' in found.detail and 'scale or unit' in found.detail
    assert dc.check_logged_commands(_log(), system, ['u']).ok


def test_states_off_the_fitted_data_fail_the_support_check_naming_the_axis() -> None:
    rng = np.random.default_rng(0)
    data = np.column_stack([rng.uniform(-np.pi, np.pi, 2000), rng.uniform(-1, 1, 2000)])
    support = build_support(data, data, (0,), 0)
    names = ['pendulum_joint.position', 'pendulum_joint.velocity']
    near = np.column_stack([rng.uniform(-np.pi, np.pi, 300), rng.uniform(-1, 1, 300)])
    found, report = dc.check_support(near, support, names)
    assert found.ok and report['share'] <= 0.05
    far = near.copy()
    far[:, 1] += 5.0
    found, report = dc.check_support(far, support, names)
    assert not found.ok and 'pendulum_joint.velocity' in found.detail
    assert dc.check_support(near, None, names)[0].ok


def test_parity_passes_within_the_tolerance_and_names_the_worst_state() -> None:
    offline = np.linspace(-1, 1, 10).reshape(-1, 1)
    assert dc.check_parity(offline + 1e-9, offline).ok
    sent = offline.copy()
    sent[7] += 1e-3
    found = dc.check_parity(sent, offline)
    assert not found.ok and 'at state 7' in found.detail and '0.001' in found.detail
    sent[3] = np.nan
    assert 'unanswered' in dc.check_parity(sent + 0.0, offline, 1.0).detail


def test_offline_commands_go_through_the_rate_limit_as_the_server_does() -> None:
    cfg = load_setup(None, overrides={'policy_server': {'max_rate': [10.0]}})
    system = make_system(cfg)
    states = np.zeros((4, 2))
    times = np.arange(4, dtype=np.int64) * 50_000_000

    def jump(x: np.ndarray) -> np.ndarray:
        return np.array([[-2.0], [2.0], [2.0], [2.0]])[:len(x)]

    out = dc.offline_commands(jump, states, times, system, limits_of(cfg), slice(0, 1))
    assert out[:, 0] == pytest.approx([-2.0, -1.5, -1.0, -0.5])
    sent = np.array([[-2.0], [0.0], [0.5], [1.0]])
    followed = dc.offline_commands(jump, states, times, system, limits_of(cfg), slice(0, 1), sent)
    assert followed[:, 0] == pytest.approx([-2.0, -1.5, 0.5, 1.0])


def test_an_onnx_contract_for_another_setup_is_named() -> None:
    cfg = load_setup(None)
    files = {'config.yaml': 'a' * 64, 'actor.state.pt': 'b' * 64}
    expected = contract_of(cfg, files)
    assert dc.check_contract(expected, expected).ok
    assert 'no actor.onnx' in dc.check_contract(None, expected).detail
    other = contract_of(cfg.override({'system': {'dt': 0.02}}), files)
    found = dc.check_contract(other, expected)
    assert not found.ok and "['dt']" in found.detail


def test_the_report_names_what_failed() -> None:
    text = dc.render([dc.Finding('rate', False, 'x'), dc.Finding('joints', True, 'y')],
                     {'run': 'R', 'bag': 'B'})
    assert text.splitlines()[-1] == 'deploy check: FAILED: rate'
    assert '  FAIL rate: x' in text and '  ok   joints: y' in text


@pytest.mark.parametrize('kind', ['every state twice', 'back 1 s every 20', 'going backwards'])
def test_stamps_that_repeat_or_go_back_fail_the_rate_check_in_one_line(kind: str) -> None:
    cfg = load_setup(None)
    t = np.arange(400, dtype=np.int64) * 50_000_000 + 1
    times = {'every state twice': np.repeat(t[:200], 2),
             'back 1 s every 20': t - (np.arange(400) // 20) * 1_000_000_000,
             'going backwards': t[::-1]}[kind]
    found = dc.check_rate(times, cfg)
    assert not found.ok and 'stamps are not a clock' in found.detail and '\n' not in found.detail
    assert dc.check_rate(t, cfg).ok  # the same states, stamped by a clock: 20 Hz, passes
