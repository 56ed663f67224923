"""
A node declares the keys of the sections it reads, each with its description; no other key.

`ros2 param set` refuses a structural key with the reason and applies a live one (through the
parameter services, as ros2cli calls them).
"""

from __future__ import annotations

from pathlib import Path

from node_helpers import linear_pendulum_run, params
from poem_ros.nodes.parameters import in_scope, ROS_OWN
from poem_ros.schema import key_descriptions
from poem_ros.settings import Setup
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


def _config_keys(names: list[str]) -> set[str]:
    """Return the config keys among a node's parameter names (not rclpy's own, not QoS)."""
    return {n for n in names if n not in ROS_OWN and not n.startswith('qos_overrides.')}


def test_every_key_the_node_reads_is_listed_with_its_description(executor, served) -> None:
    from poem_ros.nodes.policy_server import SECTIONS
    _, client, _ = served
    names = _config_keys(_call(executor, client.list_parameters()).result.names)
    keys = {k: v for k, v in key_descriptions(Setup).items() if in_scope(k, SECTIONS)}
    assert names == set(keys) and 'learner.out_dir' in names and 'learner.bags' not in names
    described = _call(executor, client.describe_parameters(sorted(keys))).descriptors
    assert len(described) == len(keys)
    for d in described:
        assert d.description == keys[d.name][0] and d.additional_constraints
    limit = next(d for d in described if d.name == 'policy_server.stale_after')
    assert '> 0' in limit.additional_constraints and 'live' in limit.additional_constraints
    asked = ['system.name', 'policy_server.stale_after', 'topics.joint_states']
    values = _call(executor, client.get_parameters(asked)).values
    assert values[0].string_value == 'pendulum' and values[1].double_value == pytest.approx(0.5)
    assert values[2].string_value == 'joint_states'


def test_teleop_declares_no_mixture_keys_and_the_learner_does(ros_context, tmp_path: Path) -> None:
    from poem_ros.nodes.learner import LearnerNode
    from poem_ros.nodes.teleop import TeleopNode
    over = {'mixture': {'components': [7]}, 'learner': {'learn_on_start': False,
                                                        'out_dir': str(tmp_path / 'runs')}}
    teleop = TeleopNode(context=ros_context, parameter_overrides=params(over))
    learner = LearnerNode(context=ros_context, parameter_overrides=params(over))
    try:
        declared = _config_keys(list(teleop._parameters))
        assert declared == {k for k in key_descriptions(Setup)
                            if k.split('.')[0] in ('system', 'topics', 'teleop')}
        assert not teleop.has_parameter('mixture.components') and not teleop.has_parameter('gamma')
        assert teleop.cfg.mixture.components == (7,)  # another node's key still resolves
        assert learner.get_parameter('mixture.components').value == [7]
        assert not learner.has_parameter('teleop.axes') and learner.has_parameter('gamma')
    finally:
        teleop.destroy_node()
        learner.destroy_node()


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
        timeout=30.0,
    )
    outside = linear_pendulum_run(tmp_path / 'elsewhere', [-2.0, -1.0])
    kept = _call(
        executor, client.set_parameters([Parameter('policy_server.actor', value=str(outside))])
    ).results[0]
    assert not kept.successful and 'outside policy_server.actor_dir' in kept.reason
    assert server.actor_path == str(second)


_CONFIGS = sorted(p.name for p in (Path(__file__).resolve().parents[2] / 'config').glob('*.yaml'))
_NODES = {
    'sim': 'poem_ros.nodes.sim:SimNode',
    'behaviour': 'poem_ros.nodes.behaviour:BehaviourNode',
    'teleop': 'poem_ros.nodes.teleop:TeleopNode',
    'recorder': 'poem_ros.nodes.recorder:RecorderNode',
    'learner': 'poem_ros.nodes.learner:LearnerNode',
    'policy_server': 'poem_ros.nodes.policy_server:PolicyServerNode',
}
"""Every node that reads a user's config at start (shadow_check needs a run to start)."""


@pytest.mark.parametrize('config', _CONFIGS)
@pytest.mark.parametrize('node', sorted(_NODES))
def test_each_node_starts_on_each_shipped_params_file_unchanged(
        node: str, config: str, tmp_path: Path) -> None:
    # rcl hands `angle_joints: []` over unset; it must mean the empty list the file wrote
    import importlib
    import rclpy
    from rclpy.context import Context
    from poem_ros.errors import PoemError
    from poem_ros.settings import load_setup, packaged_config
    path = packaged_config(config)
    module, name = _NODES[node].split(':')
    cls = getattr(importlib.import_module(module), name)
    ctx = Context()
    rclpy.init(context=ctx, args=[
        '--ros-args', '--params-file', str(path), '-p', f'recorder.out:={tmp_path / "bags"}',
        '-p', f'learner.out_dir:={tmp_path / "runs"}', '-p', 'learner.learn_on_start:=false',
        '-p', 'policy_server.autostart:=false'])
    try:
        try:
            made = cls(context=ctx)
        except PoemError as exc:  # a node this config cannot run says why, in its own words
            assert (node == 'sim' and config == 'robot.yaml' and 'no simulator' in str(exc)
                    or node == 'teleop' and 'teleop.axes needs one axis per action' in str(exc)
                    and 'robot' not in config), str(exc)
            return
        try:
            assert made.cfg.system == load_setup(path).system   # what the poem CLI reads
        finally:
            getattr(made, 'close', lambda: None)()
            made.destroy_node()
    finally:
        rclpy.try_shutdown(context=ctx)
