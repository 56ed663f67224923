"""
Every config key is a declared parameter with its description.

`ros2 param set` refuses a structural key with the reason and applies a live one (through the
parameter services, as ros2cli calls them).
"""

from __future__ import annotations

from pathlib import Path

from node_helpers import linear_pendulum_run, params
from poem_ros.settings import key_descriptions
import pytest
from ros_helpers import spin_until


def _call(executor, future, timeout: float = 10.0):
    assert spin_until(executor, future.done, timeout=timeout)
    return future.result()


@pytest.fixture
def served(ros_context, executor, tmp_path: Path):
    from poem_ros.nodes.policy_server import PolicyServerNode
    from rclpy.node import Node
    from rclpy.parameter_client import AsyncParameterClient
    first = linear_pendulum_run(tmp_path / 'runs' / 'run_0000', [-1.0, -0.5])
    server = PolicyServerNode(context=ros_context, parameter_overrides=params(
        {'policy_server': {'actor': str(first), 'actor_dir': str(tmp_path / 'runs')}}))
    probe = Node('param_probe', context=ros_context)
    executor.add_node(server)
    executor.add_node(probe)
    client = AsyncParameterClient(probe, 'policy_server')
    assert spin_until(executor, lambda: client.services_are_ready(), timeout=10.0)
    return server, client, tmp_path


def test_every_key_is_listed_with_its_description(executor, served) -> None:
    _, client, _ = served
    names = set(_call(executor, client.list_parameters()).result.names)
    keys = key_descriptions()
    assert set(keys) <= names
    described = _call(executor, client.describe_parameters(sorted(keys))).descriptors
    assert len(described) == len(keys)
    for d in described:
        assert d.description == keys[d.name][0] and d.additional_constraints
    limit = next(d for d in described if d.name == 'policy_server.stale_after')
    assert '> 0' in limit.additional_constraints and 'live' in limit.additional_constraints
    values = _call(
        executor, client.get_parameters(['system.name', 'gamma', 'guard.ensemble'])
    ).values
    assert values[0].string_value == 'pendulum' and values[1].double_value == pytest.approx(0.98)
    assert values[2].integer_value == 1


def test_a_structural_key_is_refused_with_the_reason_and_a_live_one_applied(
    executor, served
) -> None:
    from rclpy.parameter import Parameter
    server, client, tmp_path = served
    refused = _call(
        executor, client.set_parameters([Parameter('system.max_torque', value=5.0)])
    ).results[0]
    assert (
        not refused.successful
        and 'read once at start' in refused.reason
        and 'policy_server.stale_after' in refused.reason
    )
    assert server.cfg.system.max_torque == 2.0
    applied = _call(
        executor, client.set_parameters([Parameter('policy_server.stale_after', value=0.25)])
    ).results[0]
    assert applied.successful and server.opts.stale_after == 0.25
    out_of_range = _call(
        executor, client.set_parameters([Parameter('policy_server.stale_after', value=-1.0)])
    )
    assert not out_of_range.results[0].successful and 'above 0' in out_of_range.results[0].reason
    second = linear_pendulum_run(tmp_path / 'runs' / 'run_0001', [-2.0, -1.0])
    swapped = _call(
        executor, client.set_parameters([Parameter('policy_server.actor', value=str(second))])
    )
    assert swapped.results[0].successful
    assert spin_until(
        executor,
        lambda: (server._install_pending() or server.actor_path) == str(second),
        timeout=5.0,
    )
    outside = linear_pendulum_run(tmp_path / 'elsewhere', [-2.0, -1.0])
    kept = _call(
        executor, client.set_parameters([Parameter('policy_server.actor', value=str(outside))])
    ).results[0]
    assert not kept.successful and 'outside policy_server.actor_dir' in kept.reason
    assert server.actor_path == str(second)
