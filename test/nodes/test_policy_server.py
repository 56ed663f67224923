"""
The policy server in-process.

answers, clamps, never NaN, hot-swaps, refuses bad files, goes quiet safely when states stop.
"""

from __future__ import annotations

import math
import os
from pathlib import Path

from diagnostic_msgs.msg import DiagnosticStatus
from node_helpers import (deployable_pendulum_run, linear_pendulum_actor, linear_pendulum_run,
                          params, Payload, seal, start_server, wait_connected)
import numpy as np
from poem_ros.nodes.server_health import health
import pytest
from ros_helpers import spin_until
import torch


def test_answers_each_state_with_the_actor_and_clamps(ros_context, executor, rig, actor_file):
    server = start_server(ros_context, executor, {'policy_server': {'actor': str(actor_file)}})
    wait_connected(executor, rig, server)
    assert rig.answer(0.3, -0.2) == pytest.approx([2.0 * math.tanh((-0.3 + 0.1) / 2.0)], rel=1e-12)
    big = rig.answer(100.0, 0.0)
    assert -2.0 <= big[0] <= 2.0
    assert server.answered == 2 and server.latency.summary()['count'] == 2


def test_exploration_noise_is_seeded_and_stays_within_the_limits(
    ros_context, executor, rig, actor_file
):
    server = start_server(
        ros_context,
        executor,
        {'policy_server': {'actor': str(actor_file), 'explore_std': 0.5, 'seed': 3}},
    )
    wait_connected(executor, rig, server)
    clean = 2.0 * math.tanh((-0.3 + 0.1) / 2.0)
    noisy = [rig.answer(0.3, -0.2)[0] for _ in range(40)]
    expected = np.clip(clean + np.random.default_rng(3).normal(0.0, 0.5, size=40), -2.0, 2.0)
    assert noisy == pytest.approx(expected.tolist(), rel=1e-12)
    assert 0.3 < float(np.std(noisy)) < 0.7


def test_status_says_the_actor_and_the_listeners_its_commands_reach(
    ros_context, executor, rig, actor_file
):
    from diagnostic_msgs.msg import DiagnosticArray
    from poem_ros.nodes.runtime import latched, status_values
    seen = []
    rig.node.create_subscription(
        DiagnosticArray,
        '/policy_server/status',
        lambda m: seen.append(status_values(m)),
        latched(),
    )
    server = start_server(ros_context, executor, {'policy_server': {'actor': str(actor_file)}})
    wait_connected(executor, rig, server)
    assert spin_until(
        executor, lambda: bool(seen) and seen[-1][1]['listeners'] == '1', timeout=10.0
    )
    message, values = seen[-1]
    assert (
        message == 'serving' and values['actor'] == str(actor_file) and values['answered'] == '0'
    )
    rig.answer(0.3, -0.2)
    assert spin_until(executor, lambda: seen[-1][1]['answered'] == '1', timeout=10.0)


def test_nonfinite_states_and_unknown_joints_are_ignored(ros_context, executor, rig, actor_file):
    server = start_server(ros_context, executor, {'policy_server': {'actor': str(actor_file)}})
    wait_connected(executor, rig, server)
    rig.send(float('nan'), 0.0)
    rig.send(0.1, 0.0, name='elbow')
    assert spin_until(
        executor, lambda: server.ignored == 1 and server.other_joints == 1, timeout=5.0
    )
    assert rig.commands == []
    assert np.isfinite(rig.answer(0.1, 0.0)).all()


def test_nan_actor_output_becomes_zero_effort(ros_context, executor, rig, tmp_path):
    from poem_ros.learn.actor_gate import check_actor
    from poem_ros.learn.run_seal import read_sealed_run
    from poem_ros.served_actor import ServedActor, torch_answer

    class Half(torch.nn.Module):
        """Finite on the load check (zeros), NaN for large states."""

        def forward(self, s: torch.Tensor) -> torch.Tensor:
            return torch.where(
                s[:, :1] > 10.0, torch.full_like(s[:, :1], float('nan')), s[:, :1] * 0.0
            )

    run = linear_pendulum_run(tmp_path / 'run', [-1.0, -0.5])
    server = start_server(ros_context, executor, {'policy_server': {'actor': str(run)}})
    module = check_actor(Half(), tmp_path / 'half', server.system, server.probes)
    server._pending = (ServedActor(torch_answer(module), read_sealed_run(run), 'torch', None),
                       'half')
    server._install_pending()  # an actor that passes the gate and still answers NaN somewhere
    wait_connected(executor, rig, server)
    assert rig.answer(20.0, 0.0) == [0.0]
    assert server.nonfinite == 1


def test_hot_swap_on_announcement_and_corrupt_file_keeps_the_old_actor(
    ros_context, executor, rig, actor_file, tmp_path
):
    from std_msgs.msg import String

    server = start_server(
        ros_context,
        executor,
        {'policy_server': {'actor': str(actor_file), 'actor_dir': str(tmp_path)}},
    )
    wait_connected(executor, rig, server)
    before = rig.answer(0.5, 0.0)
    new = linear_pendulum_run(tmp_path / 'run_new', [0.5, 0.0])
    rig.policy.publish(String(data=str(new)))
    assert spin_until(executor, lambda: server.swaps == 2, timeout=20.0)
    after = rig.answer(0.5, 0.0)
    assert after == pytest.approx([2.0 * math.tanh(0.25 / 2.0)]) and after != before
    corrupt = linear_pendulum_run(tmp_path / 'run_corrupt', [0.1, 0.0])
    (corrupt / 'actor.state.pt').write_bytes((new / 'actor.state.pt').read_bytes()[:200])
    rig.policy.publish(String(data=str(corrupt)))
    assert spin_until(executor, lambda: server.refused_actors == 1, timeout=20.0)
    assert server.actor_path == str(new) and rig.answer(0.5, 0.0) == after


def test_waits_without_actor_and_sends_zero_when_states_stop(ros_context, executor, rig, tmp_path):
    from std_msgs.msg import String
    run = linear_pendulum_run(tmp_path / 'run_0000', [-1.0, -0.5])
    server = start_server(
        ros_context, executor, {'policy_server': {'stale_after': 0.3, 'actor_dir': str(tmp_path)}}
    )
    rig.send(0.1, 0.0)
    assert spin_until(executor, lambda: False, timeout=0.5) is False
    assert server.pub_cmd is None and rig.commands == []
    rig.policy.publish(String(data=str(run)))
    wait_connected(executor, rig, server)
    rig.answer(0.1, 0.0)
    n = len(rig.commands)
    assert spin_until(executor, lambda: len(rig.commands) > n, timeout=5.0)
    assert rig.commands[-1] == [0.0]


def test_a_stream_of_unusable_states_ends_in_exactly_one_zero_command(
    ros_context, executor, rig, actor_file
):
    """
    Neither NaN states nor states of unknown joints are fresh states.

    The last torque does not stay applied.
    """
    server = start_server(
        ros_context, executor, {'policy_server': {'actor': str(actor_file), 'stale_after': 0.3}}
    )
    wait_connected(executor, rig, server)
    assert rig.answer(0.5, 0.0) != [0.0]
    n = len(rig.commands)
    sent = 0  # at least 1.5 s of unusable states (five times stale_after), until the zero came
    while sent < 30 or (len(rig.commands) == n and sent < 1200):
        rig.send(float('nan'), 0.0) if sent % 2 else rig.send(0.5, 0.0, name='other_joint')
        sent += 1
        spin_until(executor, lambda: False, timeout=0.05)
    during = list(
        rig.commands[n:]
    )  # before the stream stops: silence alone would also end in a zero
    assert spin_until(
        executor, lambda: server.ignored + server.other_joints >= sent, timeout=30.0
    )
    spin_until(executor, lambda: False, timeout=0.6)
    assert during == [[0.0]] and rig.commands[n:] == [[0.0]]


def test_announced_paths_outside_the_actor_dir_are_refused_unopened(
    ros_context, executor, rig, actor_file, tmp_path
):
    """
    Any node on the domain can announce a path.

    One outside policy_server.actor_dir is never opened.
    """
    import zipfile

    from std_msgs.msg import String
    trusted = tmp_path / 'runs'
    trusted.mkdir()
    server = start_server(
        ros_context,
        executor,
        {'policy_server': {'actor': str(actor_file), 'actor_dir': str(trusted)}},
    )
    wait_connected(executor, rig, server)
    marker = tmp_path / 'marker'
    evil = tmp_path / 'evil.pt2'
    with zipfile.ZipFile(
        evil, 'w'
    ) as z:  # a real-looking archive whose sample inputs are a pickle payload
        z.writestr(
            'evil/data/sample_inputs/model.pt', __import__('pickle').dumps(Payload(marker))
        )
    lone = linear_pendulum_actor(
        trusted / 'lone.pt2', [-1.0, -0.5]
    )  # a valid export, but no weights-only state
    for announced in (str(evil), '/etc/passwd', str(trusted / '..' / 'evil.pt2'), str(lone)):
        refused = server.refused_actors
        rig.policy.publish(String(data=announced))
        assert spin_until(executor, lambda: server.refused_actors == refused + 1, timeout=20.0)
    assert not marker.exists() and server.actor_path == str(actor_file) and server.swaps == 1


def test_hostile_announcements_are_counted_refusals_not_thread_tracebacks(
    ros_context, executor, rig, actor_file, tmp_path
):
    """A 100 000-character path, a symlink out of actor_dir: refused, counted, the actor kept."""
    from std_msgs.msg import String
    trusted = tmp_path / 'runs'
    server = start_server(ros_context, executor,
                          {'policy_server': {'actor': str(actor_file), 'actor_dir': str(trusted)}})
    wait_connected(executor, rig, server)
    linked = linear_pendulum_run(trusted / 'run_linked', [-0.2, 0.0])
    outside = tmp_path / 'outside.pt'
    os.replace(linked / 'actor.state.pt', outside)
    (linked / 'actor.state.pt').symlink_to(outside)
    for announced in ('x' * 100_000, str(linked)):
        refused = server.refused_actors
        rig.policy.publish(String(data=announced))
        assert spin_until(executor, lambda: server.refused_actors == refused + 1, timeout=20.0)
    assert server.actor_path == str(actor_file) and server.swaps == 1
    level, message = health({'refused_actors': 2, 'clamped': 0, 'dropped': 0, 'too_old': 0,
                             'nonfinite': 0, 'actor': 'a', 'answered': 1}, {}, True, False, 5.0)
    assert level == DiagnosticStatus.WARN and '2 refused actors' in message


def test_with_a_trusted_key_only_signed_runs_are_served(ros_context, executor, rig, tmp_path):
    """Signed run served; its tampered summary, an unsigned run and another key's run refused."""
    import json

    from std_msgs.msg import String
    runs, keys = tmp_path / 'runs', tmp_path / 'keys'
    keys.mkdir()
    (keys / 'poem.key').write_bytes(b'k' * 32)
    (keys / 'poem.key').chmod(0o600)

    def signed(name: str, gain: list[float], key: bytes | None) -> Path:
        return seal(deployable_pendulum_run(runs / name, gain), key)

    good = signed('run_0000', [-1.0, -0.5], b'k' * 32)
    server = start_server(ros_context, executor, {'policy_server': {
        'actor': str(good), 'actor_dir': str(runs), 'trusted_key': str(keys / 'poem.key')}})
    assert server.actor_path == str(good) and server.key == b'k' * 32
    wait_connected(executor, rig, server)
    tampered = signed('run_0001', [0.3, 0.0], b'k' * 32)
    summary = json.loads((tampered / 'summary.json').read_text())
    summary['signature']['value'] = '0' * 64
    (tampered / 'summary.json').write_text(json.dumps(summary))
    for bad in (tampered, signed('run_0002', [0.3, 0.0], None),
                signed('run_0003', [0.3, 0.0], b'z' * 32)):
        refused = server.refused_actors
        rig.policy.publish(String(data=str(bad)))
        assert spin_until(executor, lambda: server.refused_actors == refused + 1, timeout=20.0)
    again = signed('run_0004', [0.5, 0.0], b'k' * 32)
    rig.policy.publish(String(data=str(again)))
    assert spin_until(executor, lambda: server.swaps == 2, timeout=20.0)


def test_a_trusted_key_inside_the_actor_dir_stops_the_node(ros_context, tmp_path):
    from poem_ros.errors import ConfigError
    from poem_ros.nodes.policy_server import PolicyServerNode
    (tmp_path / 'poem.key').write_bytes(b'k' * 32)
    with pytest.raises(ConfigError, match='inside policy_server.actor_dir'):
        PolicyServerNode(context=ros_context, parameter_overrides=params({'policy_server': {
            'actor_dir': str(tmp_path), 'trusted_key': str(tmp_path / 'poem.key')}}))


def test_a_flood_is_reported_honestly_and_a_backlog_is_not_answered_late(
    ros_context, executor, rig, actor_file
):
    """
    States the queue dropped are counted, the delay from publication is reported.

    And states that waited longer than policy_server.max_age are skipped instead of answered late.
    """
    import time

    server = start_server(
        ros_context, executor, {'policy_server': {'actor': str(actor_file), 'max_age': 0.3}}
    )
    wait_connected(executor, rig, server)
    rig.answer(0.5, 0.0)
    for _ in range(2000):  # far faster than anything is taken off the queue (depth 10)
        rig.send(0.5, 0.0)
    time.sleep(0.6)  # every queued state is now older than max_age
    spin_until(executor, lambda: False, timeout=1.0)
    assert server.too_old >= 1 and server.latency.dropped >= 1000
    n = len(rig.commands)
    assert (
        rig.answer(0.5, 0.0) != [0.0] and len(rig.commands) == n + 1
    )  # a fresh state is answered at once
    summary = server.latency.summary()
    assert (
        summary['sent_to_command_max_us'] >= summary['p50_us']
        and summary['sent_to_command_p50_us'] > 0
    )


def test_at_rate_hz_the_latest_of_fast_states_is_answered_at_that_rate(
    ros_context, executor, rig, actor_file
):
    """
    States far faster than rate_hz: one command per tick on the newest state, not one per state.

    Counted over three ticks, not a span of wall time: at 2 Hz even a machine ten times slower
    than an idle one sends dozens of states a tick.
    """
    import time

    server = start_server(
        ros_context, executor, {'policy_server': {'actor': str(actor_file), 'rate_hz': 2.0}}
    )
    wait_connected(executor, rig, server)
    sent, hang = 0, time.monotonic() + 60.0
    while len(rig.commands) < 3 and time.monotonic() < hang:  # states as fast as they are taken
        rig.send(0.5, 0.0)
        sent += 1
        executor.spin_once(timeout_sec=0.002)
    got = len(rig.commands)
    assert 3 <= got < sent / 2, (got, sent)
    assert rig.commands[-1] == pytest.approx([2.0 * math.tanh(-0.5 / 2.0)], abs=1e-9)


def _transition(executor, node, service: str, transition_id: int) -> bool:
    """
    One lifecycle transition through the node's change_state service.

    As a lifecycle manager asks for it (one client per service, kept on the node across transitions
    as a manager keeps it).
    """
    from lifecycle_msgs.msg import Transition
    from lifecycle_msgs.srv import ChangeState
    clients = node.__dict__.setdefault('lifecycle_clients', {})
    if service not in clients:
        clients[service] = node.create_client(ChangeState, service)
    client = clients[service]
    assert spin_until(executor, client.service_is_ready, timeout=30.0)
    future = client.call_async(ChangeState.Request(transition=Transition(id=transition_id)))
    assert spin_until(executor, future.done, timeout=10.0)
    return future.result().success


def test_a_lifecycle_manager_configures_activates_and_deactivates_it(
    ros_context, executor, rig, actor_file
):
    """
    No command before activate; commands while active.

    The safe command once on deactivate, then silence.
    """
    from lifecycle_msgs.msg import Transition
    from rclpy.parameter import Parameter

    server = start_server(
        ros_context, executor, {'policy_server': {'actor': str(actor_file), 'autostart': False}}
    )
    assert server.actor is None
    for _ in range(5):
        rig.send(0.5, 0.0)
        spin_until(executor, lambda: False, timeout=0.05)
    assert rig.commands == []
    assert _transition(
        executor, rig.node, '/policy_server/change_state', Transition.TRANSITION_CONFIGURE
    )
    assert server.actor is not None
    rig.send(0.5, 0.0)
    spin_until(executor, lambda: False, timeout=0.3)
    assert rig.commands == []  # configured, not active
    assert _transition(
        executor, rig.node, '/policy_server/change_state', Transition.TRANSITION_ACTIVATE
    )
    wait_connected(executor, rig, server)
    assert rig.answer(0.5, 0.0) == pytest.approx([2.0 * math.tanh(-0.25)], abs=1e-9)
    n = len(rig.commands)
    assert _transition(
        executor, rig.node, '/policy_server/change_state', Transition.TRANSITION_DEACTIVATE
    )
    for _ in range(5):
        rig.send(0.5, 0.0)
        spin_until(executor, lambda: False, timeout=0.05)
    # stale_after short only now: while active, a busy machine's pause would send a stale zero
    assert server.set_parameters([Parameter('policy_server.stale_after', value=0.3)])[0].successful
    assert spin_until(  # the stale check has run past stale_after: no stale command either
        executor, lambda: server._stale_reported and len(rig.commands) > n, timeout=30.0
    )
    spin_until(executor, lambda: False, timeout=0.3)
    assert rig.commands[n:] == [[0.0]]


def test_a_bad_actor_fails_configure(ros_context, executor, rig, tmp_path):
    from lifecycle_msgs.msg import Transition
    missing = tmp_path / 'no_run'
    server = start_server(
        ros_context, executor, {'policy_server': {'actor': str(missing), 'autostart': False}}
    )
    assert not _transition(
        executor, rig.node, '/policy_server/change_state', Transition.TRANSITION_CONFIGURE
    )
    assert server.actor is None and server.refused_actors == 1


def test_a_best_effort_driver_is_heard_with_state_qos_best_effort(
    ros_context, executor, rig, actor_file
):
    from rclpy.qos import qos_profile_sensor_data
    from sensor_msgs.msg import JointState

    driver = rig.node.create_publisher(
        JointState, '/pendulum/joint_states', qos_profile_sensor_data
    )
    strict = start_server(ros_context, executor, {'policy_server': {'actor': str(actor_file)}})
    spin_until(executor, lambda: False, timeout=0.5)
    assert (
        driver.get_subscription_count() == 0
    )  # a reliable subscription does not match a best-effort publisher
    strict.destroy_node()
    executor.remove_node(strict)
    server = start_server(ros_context, executor, {'policy_server': {'actor': str(actor_file)},
                                                  'topics': {'state_qos': 'best_effort'}})
    assert spin_until(
        executor,
        lambda: driver.get_subscription_count() == 1
        and server.pub_cmd is not None
        and server.pub_cmd.get_subscription_count() > 0,
        timeout=10.0,
    )
    n = len(rig.commands)
    driver.publish(JointState(name=['pendulum_joint'], position=[0.5], velocity=[0.0]))
    assert spin_until(executor, lambda: len(rig.commands) > n, timeout=5.0)


def test_diagnostics_levels_mean_something() -> None:
    from diagnostic_msgs.msg import DiagnosticStatus
    from poem_ros.nodes.server_health import health

    now = {
        'answered': 10,
        'clamped': 0,
        'dropped': 0,
        'too_old': 0,
        'refused_actors': 0,
        'nonfinite': 0,
        'actor': 'runs/run_0000',
        'p99_us': 800.0,
    }
    assert health(now, {}, True, False, 5.0) == (DiagnosticStatus.OK, '10 command(s)')
    assert health(now, {}, False, True, 5.0) == (DiagnosticStatus.OK, 'inactive')
    level, message = health(
        {**now, 'clamped': 3, 'p99_us': 9000.0}, {'clamped': 1}, True, True, 5.0
    )
    assert level == DiagnosticStatus.WARN
    assert message == 'no fresh state (zero effort sent); 2 clamped; slow: p99 9.00 ms > 5 ms'
    assert health({**now, 'actor': ''}, {}, True, False, 5.0)[1] == 'active without an actor'


def test_diagnostics_go_to_slash_diagnostics_and_warn_when_states_stop(
    ros_context, executor, rig, actor_file
):
    from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
    got: list = []
    rig.node.create_subscription(
        DiagnosticArray, '/diagnostics', lambda m: got.append(m.status[0]), 10
    )
    server = start_server(
        ros_context,
        executor,
        {'policy_server': {'actor': str(actor_file), 'report_every_s': 0.2, 'stale_after': 0.3}},
    )
    wait_connected(executor, rig, server)
    rig.answer(0.5, 0.0)
    assert spin_until(
        executor,
        lambda: any(
            s.level == DiagnosticStatus.WARN and 'no fresh state' in s.message for s in got
        ),
        timeout=30.0,
    )
    assert got[-1].name == '/policy_server: policy'


def test_a_destroyed_server_leaves_the_graph(ros_context, executor, rig, actor_file):
    """
    Its lifecycle services go with it.

    A stale change_state left behind blocks every later lifecycle manager.
    """
    server = start_server(ros_context, executor, {'policy_server': {'actor': str(actor_file)}})
    assert spin_until(executor, lambda: 'policy_server' in rig.node.get_node_names(), timeout=10.0)
    executor.remove_node(server)
    server.destroy_node()
    assert spin_until(
        executor,
        lambda: 'policy_server' not in rig.node.get_node_names()
        and rig.node.count_services('/policy_server/change_state') == 0,
        timeout=10.0,
    )
