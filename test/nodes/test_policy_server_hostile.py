"""
The policy server against hostile runs and a failing backend: the node stays up and safe.

An unsigned run whose actor.onnx is a Loop of 10¹² trips (its hashes recomputed) is refused
without running it, and the good run announced next is installed (before, the gate hung on the
Loop and no later run was ever installed); a backend that raises on a state is the safe command
and one line, and the next state is answered again; repeated stamps are counted and hold the
rate limit instead of re-opening it.
"""

from __future__ import annotations

from dataclasses import replace
import shutil
import time

from node_helpers import deployable_pendulum_run, seal, start_server, wait_connected
import numpy as np
import pytest
from ros_helpers import spin_until


def _hostile_run(good, where, kind: str):
    """Return a copy of ``good`` whose actor.onnx is the hostile graph ``kind``, resealed."""
    from hostile_onnx import hostile, spliced  # onnx: the onnxruntime extra
    shutil.copytree(good, where)
    (where / 'actor.onnx').write_bytes(spliced(where, *hostile(kind)))
    return seal(where)


def test_a_looping_graph_is_refused_and_the_next_good_run_is_installed(
        ros_context, executor, rig, tmp_path) -> None:
    from std_msgs.msg import String
    good = deployable_pendulum_run(tmp_path / 'run_good', [-1.0, -0.5])
    loop = _hostile_run(good, tmp_path / 'run_loop', 'Loop of 1e12 trips')
    server = start_server(ros_context, executor, {'policy_server': {
        'actor_dir': str(tmp_path), 'backend': 'onnxruntime', 'max_unsupported_s': 0.0}})
    rig.policy.publish(String(data=str(loop)))
    assert spin_until(executor, lambda: server.refused_actors == 1, timeout=20.0)
    assert server.actor is None
    rig.policy.publish(String(data=str(good)))
    assert spin_until(executor, lambda: server.swaps == 1, timeout=20.0)
    wait_connected(executor, rig, server)
    assert server.actor_path == str(good) and server.actor.backend == 'onnxruntime'
    assert rig.answer(0.3, -0.2) == pytest.approx([2.0 * np.tanh((-0.3 + 0.1) / 2.0)])


def test_a_backend_that_raises_sends_the_safe_command_and_the_node_stays_up(
        ros_context, executor, rig, tmp_path) -> None:
    """A graph that evaded the gate (run by onnxruntime, its structure never checked)."""
    import onnxruntime
    good = deployable_pendulum_run(tmp_path / 'run_good', [-1.0, -0.5])
    bad = _hostile_run(good, tmp_path / 'run_bad', 'Reshape fails at batch 1')
    session = onnxruntime.InferenceSession((bad / 'actor.onnx').read_bytes())
    server = start_server(ros_context, executor, {'policy_server': {
        'actor': str(good), 'backend': 'onnxruntime', 'max_unsupported_s': 0.0}})
    wait_connected(executor, rig, server)
    served = server.actor
    server.actor = replace(served, answer=lambda x: session.run(None, {'state': x})[0])
    assert rig.answer(0.3, -0.2) == [0.0] and server.failed == 1
    server.actor = served
    assert rig.answer(0.3, -0.2) == pytest.approx([2.0 * np.tanh((-0.3 + 0.1) / 2.0)])
    from poem_ros.nodes.server_health import health
    level, message = health({'failed': 1, 'late': 2, 'bad_stamps': 3, 'actor': 'r',
                             'answered': 5}, {}, True, False, 5.0)
    assert '1 failed' in message and '2 late' in message and '3 bad stamps' in message


@pytest.mark.parametrize('deadline_ms, late', [(0.0, 1), (20_000.0, 0)])
def test_an_answer_after_its_deadline_is_the_safe_command_unless_the_deadline_is_longer(
        ros_context, executor, rig, tmp_path, deadline_ms: float, late: int) -> None:
    """
    A backend 0.3 s slow: late for the pendulum's 50 ms period, in time for a 20 s deadline.

    What `poem deploy-check` relies on: its replay sets the deadline out of a busy machine's way.
    """
    good = deployable_pendulum_run(tmp_path / 'run_good', [-1.0, -0.5])
    server = start_server(ros_context, executor, {'policy_server': {
        'actor': str(good), 'max_unsupported_s': 0.0, 'deadline_ms': deadline_ms}})
    wait_connected(executor, rig, server)
    served = server.actor
    server.actor = replace(served, answer=lambda x: (time.sleep(0.3), served.answer(x))[1])
    right = pytest.approx([2.0 * np.tanh((-0.3 + 0.1) / 2.0)])
    assert rig.answer(0.3, -0.2) == ([0.0] if late else right) and server.late == late


def test_repeated_stamps_are_counted_and_hold_the_rate_limit(
        ros_context, executor, rig, tmp_path) -> None:
    from poem_ros.nodes.runtime import stamp
    from sensor_msgs.msg import JointState
    run = deployable_pendulum_run(tmp_path / 'run', [1.0, 0.0])
    server = start_server(ros_context, executor, {'policy_server': {
        'actor': str(run), 'max_rate': [1.0], 'max_unsupported_s': 0.0}})
    wait_connected(executor, rig, server)
    sent = []
    for t, theta in ((1.0, 0.0), (1.05, 2.0), (1.05, 2.0), (1.05, 2.0), (1.0, 2.0)):
        msg = JointState(name=['pendulum_joint'], position=[theta], velocity=[0.0], effort=[])
        msg.header.stamp = stamp(int(round(t * 1e9)))
        n = len(rig.commands)
        rig.states.publish(msg)
        assert spin_until(executor, lambda: len(rig.commands) > n, timeout=5.0)
        sent.append(rig.commands[-1][0])
    assert sent[1] == pytest.approx(0.05)  # 1 N·m/s for 0.05 s
    assert sent[2:] == pytest.approx([0.05] * 3)  # no time passed: held, not 0.05 more each
    assert server.stamps.duplicates == 2 and server.stamps.backwards == 1
