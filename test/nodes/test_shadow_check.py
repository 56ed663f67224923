"""
The live deploy check in-process: a shadow policy server and the shadow_check node beside it.

Stamped states at the learned rate pass with every shadow command equal to the offline actor's;
states at another rate fail, named, and the node ends failed.
"""

from __future__ import annotations

from node_helpers import deployable_pendulum_run, params, start_server
import numpy as np
import pytest
from ros_helpers import spin_until

SHADOW = {'topics': {'commands': 'shadow/commands'}}


def _shadow_pair(ros_context, executor, run, states: int):
    """Start the shadow server and the check on ``run``; return the check node."""
    from poem_ros.nodes.shadow_check import ShadowCheckNode
    start_server(ros_context, executor, {**SHADOW, 'policy_server': {
        'actor': str(run), 'rate_hz': 0.0, 'max_unsupported_s': 0.0}})
    check = ShadowCheckNode(context=ros_context, parameter_overrides=params(
        {**SHADOW, 'shadow_check': {'run': str(run), 'states': states}}))
    executor.add_node(check)
    return check


def _stream(executor, rig, check, period: float, n: int) -> None:
    """Publish ``n`` stamped pendulum states ``period`` s apart until the check has judged."""
    from poem_ros.nodes.runtime import stamp
    from sensor_msgs.msg import JointState
    assert spin_until(executor, lambda: rig.states.get_subscription_count() >= 2, timeout=10.0)
    rng = np.random.default_rng(0)
    for i in range(n):
        msg = JointState(name=['pendulum_joint'], position=[float(rng.uniform(-1, 1))],
                         velocity=[float(rng.uniform(-1, 1))], effort=[])
        msg.header.stamp = stamp(int(round((1.0 + i * period) * 1e9)))
        rig.states.publish(msg)
        spin_until(executor, lambda: False, timeout=0.01)
    assert spin_until(executor, lambda: check.finished, timeout=20.0)


@pytest.fixture
def run(tmp_path):
    """Return a deployable pendulum run fitted on |θ|, |θ̇| ≤ 1.5."""
    rng = np.random.default_rng(1)
    return deployable_pendulum_run(tmp_path / 'run', [-1.0, -0.5],
                                   rng.uniform(-1.5, 1.5, (2000, 2)))


def test_live_states_at_the_learned_rate_pass(ros_context, executor, rig, run) -> None:
    check = _shadow_pair(ros_context, executor, run, 20)
    _stream(executor, rig, check, 0.05, 40)
    assert check.result['ok'] and not check.failed, check.result['report']
    assert check.result['figures']['largest_difference'] < 1e-9
    assert 'parity' in {f['check'] for f in check.result['findings']}


def test_live_states_at_another_rate_fail_by_name(ros_context, executor, rig, run) -> None:
    check = _shadow_pair(ros_context, executor, run, 20)
    _stream(executor, rig, check, 0.004, 40)
    assert check.failed and check.result['failed'] == ['rate'], check.result['report']
