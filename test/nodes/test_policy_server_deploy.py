"""
The policy server as deployed: its backends, the limits on what it sends, its safe commands.

Rate and soft position limits cut a crafted command sequence and are counted; hold and zero on
deactivate; a policy that leaves the data's support is deactivated.
"""

from __future__ import annotations

from node_helpers import deployable_pendulum_run, start_server, wait_connected
import numpy as np
import pytest
from ros_helpers import spin_until


def _stamped(rig, executor, theta: float, omega: float, t: float) -> list[float]:
    """Send one state stamped ``t`` seconds and return the command that answers it."""
    from poem_ros.nodes.runtime import stamp
    from sensor_msgs.msg import JointState
    msg = JointState(name=['pendulum_joint'], position=[theta], velocity=[omega], effort=[])
    msg.header.stamp = stamp(int(round(t * 1e9)))
    n = len(rig.commands)
    rig.states.publish(msg)
    assert spin_until(executor, lambda: len(rig.commands) > n, timeout=5.0)
    return rig.commands[-1]


def test_the_onnxruntime_backend_serves_the_runs_actor_onnx(ros_context, executor, rig,
                                                            tmp_path) -> None:
    run = deployable_pendulum_run(tmp_path / 'run', [-1.0, -0.5])
    server = start_server(ros_context, executor,
                          {'policy_server': {'actor': str(run), 'backend': 'onnxruntime'}})
    wait_connected(executor, rig, server)
    assert server.actor.backend == 'onnxruntime'
    got = rig.answer(0.3, -0.2)
    assert got == pytest.approx([2.0 * np.tanh((-0.3 + 0.1) / 2.0)], abs=1e-12)


def test_rate_and_soft_position_limits_cut_a_crafted_sequence(ros_context, executor, rig,
                                                              tmp_path) -> None:
    """
    An actor 2·tanh(θ/2) pushes θ further out; 10 N·m/s at 20 Hz is 0.5 a step; θ ≤ 0.9 is soft.

    Each cut is counted, and /diagnostics says so.
    """
    run = deployable_pendulum_run(tmp_path / 'run', [1.0, 0.0])
    server = start_server(ros_context, executor, {
        'policy_server': {'actor': str(run), 'max_rate': [10.0], 'position_margin': 0.1,
                          'max_unsupported_s': 0.0},
        'system': {'position_low': [-1.0], 'position_high': [1.0]},
    })
    wait_connected(executor, rig, server)
    raw = [2.0 * np.tanh(th / 2.0) for th in (0.0, -0.8, -0.8, 0.95, 0.95)]
    sent = [_stamped(rig, executor, th, 0.0, 0.05 * i)[0]
            for i, th in enumerate((0.0, -0.8, -0.8, 0.95, 0.95))]
    assert sent[0] == pytest.approx(raw[0], abs=1e-12)
    assert sent[1] == pytest.approx(-0.5, abs=1e-12)  # rate: 0.5 per 0.05 s
    assert sent[2] == pytest.approx(raw[2], abs=1e-12)  # within the rate
    assert sent[3] == pytest.approx(raw[2] + 0.5, abs=1e-12)  # still negative: back from the limit
    assert sent[4] == 0.0  # rate-limited to a push further at θ 0.95 ≥ 0.9: cut
    assert (server.limits.rate_limited, server.limits.soft_limited) == (3, 1)
    from poem_ros.nodes.server_health import health
    values = {'rate_limited': 3, 'soft_limited': 1, 'actor': 'r', 'answered': 5}
    level, message = health(values, {}, True, False, 5.0)
    assert '3 rate limited' in message and '1 soft limited' in message


@pytest.mark.parametrize('safe, expected', [('zero', 0.0), ('hold', 0.4)])
def test_deactivate_sends_zero_or_holds_the_measured_position(ros_context, executor, rig,
                                                              tmp_path, safe, expected) -> None:
    run = deployable_pendulum_run(tmp_path / 'run', [-1.0, -0.5])
    server = start_server(ros_context, executor,
                          {'policy_server': {'actor': str(run), 'safe_command': safe}})
    wait_connected(executor, rig, server)
    rig.answer(0.4, 0.0)
    n = len(rig.commands)
    server.trigger_deactivate()
    assert spin_until(executor, lambda: len(rig.commands) > n, timeout=5.0)
    assert rig.commands[-1] == [expected] and not server.active


def test_a_policy_off_the_fitted_data_is_deactivated_with_the_safe_command(
        ros_context, executor, rig, tmp_path) -> None:
    """Fitted on |θ̇| ≤ 1: more than half of 0.2 s at θ̇ = 5 deactivates it; then silence."""
    rng = np.random.default_rng(0)
    fitted = np.column_stack([rng.uniform(-np.pi, np.pi, 1500), rng.uniform(-1.0, 1.0, 1500)])
    run = deployable_pendulum_run(tmp_path / 'run', [-1.0, -0.5], fitted)
    server = start_server(ros_context, executor, {'policy_server': {
        'actor': str(run), 'max_unsupported_s': 0.2, 'max_unsupported_share': 0.5}})
    wait_connected(executor, rig, server)
    for i in range(6):
        _stamped(rig, executor, 0.1, 0.2, 0.05 * i)
    assert server.active and server.unsupported_stops == 0
    out = [_stamped(rig, executor, 0.1, 5.0, 0.3 + 0.05 * i) for i in range(3)]
    assert not server.active and server.unsupported_stops == 1
    assert out[-1] == [0.0] and out[0] != [0.0]  # the third: 3 of the 4 in 0.2 s are off the data
    assert server._state_machine.current_state[1] == 'inactive'
    from sensor_msgs.msg import JointState
    n = len(rig.commands)
    rig.states.publish(JointState(name=['pendulum_joint'], position=[0.1], velocity=[0.2]))
    assert not spin_until(executor, lambda: len(rig.commands) > n, timeout=0.5)
