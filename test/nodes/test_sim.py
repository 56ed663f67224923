"""The sim node in-process: lock step with the behaviour and the recorder, bad commands, reset."""

from __future__ import annotations

from node_helpers import params, status_counts
import numpy as np
from poem_ros.bags import read_bag
from poem_ros.settings import setup_from_tree
import pytest
from ros_helpers import spin_until

COMMON = {'system': {'episode_steps': 15},
          'initial_state': {'kind': 'uniform', 'low': [-3.0, -1.0], 'high': [3.0, 1.0]}}


def test_lockstep_bag_holds_exactly_the_sims_transitions(ros_context, executor, tmp_path):
    from poem_ros.nodes.behaviour import BehaviourNode
    from poem_ros.nodes.recorder import RecorderNode
    from poem_ros.nodes.sim import SimNode
    log = tmp_path / 'sim_log.npz'
    sim = SimNode(
        context=ros_context,
        parameter_overrides=params({
            **COMMON,
            'sim': {
                'mode': 'lockstep',
                'episodes': 3,
                'min_subscribers': 2,
                'lockstep_timeout': 30.0,  # a busy machine's slow answer is still the answer
                'transition_log': str(log),
            },
        }),
    )
    beh = BehaviourNode(context=ros_context, parameter_overrides=params(COMMON))
    rec = RecorderNode(context=ros_context, parameter_overrides=params(
        {**COMMON, 'recorder': {'out': str(tmp_path / 'bags'), 'storage': 'sqlite3'}}))
    for node in (sim, beh, rec):
        executor.add_node(node)
    assert spin_until(executor, lambda: sim.finished, timeout=30.0)
    assert spin_until(executor, lambda: rec.totals['/pendulum/episode'] >= 6, timeout=5.0)
    rec.close()
    tr, problems = read_bag(tmp_path / 'bags' / 'bag_0000', setup_from_tree(COMMON))
    expected = np.load(log)
    assert problems == [] and len(tr) == 45 and sim.timeouts == 0
    for key in expected.files:
        assert np.array_equal(getattr(tr, key), expected[key]), key


def test_bad_commands_are_refused_and_never_applied(ros_context, executor):
    from poem_ros.nodes.sim import SimNode
    from rclpy.node import Node
    from std_msgs.msg import Float64MultiArray

    sim = SimNode(
        context=ros_context,
        parameter_overrides=params({
            **COMMON,
            'sim': {
                'mode': 'lockstep',
                'episodes': 1,
                'min_subscribers': 0,
                'lockstep_timeout': 0.2,
            },
        }),
    )
    probe = Node('probe', context=ros_context)
    pub = probe.create_publisher(Float64MultiArray, '/pendulum/effort_controller/commands', 10)
    executor.add_node(sim)
    executor.add_node(probe)
    assert spin_until(
        executor, lambda: sim.count_publishers('/pendulum/effort_controller/commands') > 0
    )
    assert spin_until(executor, lambda: sim.sim.running, timeout=5.0)
    for data in ([1.0, 2.0], [float('nan')], [float('inf')]):
        pub.publish(Float64MultiArray(data=data))
    assert spin_until(executor, lambda: sim.rejected == 3, timeout=5.0)
    assert sim.sim.step_in_episode == 0 or sim.timeouts > 0
    pub.publish(Float64MultiArray(data=[5.0]))
    assert spin_until(
        executor, lambda: sim.sim.step_in_episode >= 1 or not sim.sim.running, timeout=5.0
    )
    assert np.all(np.abs(sim._command) <= 2.0) and np.all(np.isfinite(sim._command))


def test_realtime_steps_on_its_timer_and_reset_service_starts_a_new_episode(ros_context, executor):
    from poem_ros.nodes.sim import SimNode
    from rclpy.node import Node
    from sensor_msgs.msg import JointState
    from std_srvs.srv import Trigger

    sim = SimNode(
        context=ros_context,
        parameter_overrides=params({
            'system': {'dt': 0.01, 'episode_steps': 1000},
            'sim': {'min_subscribers': 1, 'publish_clock': True},
        }),
    )
    probe = Node('probe', context=ros_context)
    got: list[JointState] = []
    probe.create_subscription(JointState, '/pendulum/joint_states', got.append, 50)
    client = probe.create_client(Trigger, '/sim/reset')
    executor.add_node(sim)
    executor.add_node(probe)
    assert spin_until(executor, lambda: len(got) >= 10, timeout=10.0)
    stamps = [m.header.stamp.sec * 10**9 + m.header.stamp.nanosec for m in got[:10]]
    assert (
        np.all(np.diff(stamps) == 10_000_000)
        and len(got[0].effort) == 0
        and len(got[1].effort) == 1
    )
    future = client.call_async(Trigger.Request())
    assert spin_until(executor, future.done, timeout=5.0) and future.result().success
    assert sim.sim.episode == 1
    n = len(got)
    assert spin_until(executor, lambda: len(got) > n + 2, timeout=5.0)
    assert any(len(m.effort) == 0 for m in got[n - 1:])


@pytest.mark.parametrize('command_type', ['multiarray', 'trajectory'])
def test_lockstep_applies_only_the_answer_to_the_state_awaited(
    ros_context, executor, tmp_path, command_type
):
    """
    A second commander (late or foreign answers) never gets its command applied in lock step.

    Whichever type the commands have.
    """
    from poem_ros.nodes.runtime import Commands
    from poem_ros.nodes.sim import SimNode
    from rclpy.node import Node
    from sensor_msgs.msg import JointState
    log = tmp_path / 'sim_log.npz'
    sim = SimNode(
        context=ros_context,
        parameter_overrides=params({
            **COMMON,
            'sim': {
                'mode': 'lockstep',
                'episodes': 2,
                'min_subscribers': 1,
                'lockstep_timeout': 5.0,
                'transition_log': str(log),
            },
            'topics': {'command_type': command_type},
        }),
    )
    commands = Commands(sim.cfg)
    probe = Node('commanders', context=ros_context)
    good = probe.create_publisher(commands.msg_class, '/pendulum/effort_controller/commands', 10)
    rogue = probe.create_publisher(commands.msg_class, '/pendulum/effort_controller/commands', 10)
    seen: list[JointState] = []

    def on_state(msg: JointState) -> None:
        seen.append(msg)
        if len(seen) > 1:
            rogue.publish(
                commands.answer(seen[-2], [-1.5])
            )  # the answer to the state before: late
        rogue.publish(commands.plain(np.array([-2.0])))  # untagged: another commander's
        good.publish(commands.answer(msg, [0.1 * (len(seen) % 7)]))
        rogue.publish(commands.answer(msg, [-1.0]))  # a second answer to this state

    probe.create_subscription(JointState, '/pendulum/joint_states', on_state, 50)
    for node in (sim, probe):
        executor.add_node(node)
    assert spin_until(executor, lambda: sim.finished, timeout=30.0)
    tr = np.load(log)
    assert len(tr['actions']) == 30 and sim.timeouts == 0 and sim.unpaired >= 60
    assert not np.any(
        tr['actions'] < 0
    )  # every applied action is the good commander's, none the rogue's


def _fake_recorder(ros_context, name: str = 'fake_recorder'):
    """
    Return a node whose latched ~/status the test fills with written counts.

    As a recorder's would be.
    """
    from diagnostic_msgs.msg import DiagnosticArray
    from poem_ros.nodes.runtime import latched, status_array
    from rclpy.node import Node
    node = Node(name, context=ros_context)
    pub = node.create_publisher(DiagnosticArray, '~/status', latched())
    return node, lambda counts: pub.publish(status_array(node, 'recording', counts))


def _paced(ros_context, executor, **sim_keys):
    """
    Return a lock-step sim paced by a fake recorder, and its helpers.

    ``sim_keys`` go into the sim's config; a behaviour drives it. Also the fake recorder's report
    function, the sim's published counts as its ~/status tells them, and the fake recorder's node.
    """
    from poem_ros.nodes.behaviour import BehaviourNode
    from poem_ros.nodes.sim import SimNode

    sim = SimNode(
        context=ros_context,
        parameter_overrides=params({
            **COMMON,
            'sim': {
                'mode': 'lockstep',
                'episodes': 3,
                'min_subscribers': 1,
                'pace_by': '/fake_recorder/status',
                **sim_keys,
            },
        }),
    )
    beh = BehaviourNode(context=ros_context, parameter_overrides=params(COMMON))
    rec, report = _fake_recorder(ros_context)
    heard = status_counts(rec, '/sim/status')
    for node in (sim, beh, rec):
        executor.add_node(node)
    return sim, report, heard, rec


def test_a_paced_sim_holds_its_step_while_the_recorder_is_max_unrecorded_behind(
    ros_context, executor
):
    sim, report, heard, _ = _paced(ros_context, executor, max_unrecorded=10)
    report({'/pendulum/joint_states': 0})
    assert spin_until(executor, lambda: sim._held, timeout=10.0)
    spin_until(executor, lambda: False, timeout=0.3)
    assert (
        sim.published['/pendulum/joint_states'] == 11 and sim.sim.total_steps == 10
    )  # 11 unwritten: held
    report({'/pendulum/joint_states': 5})
    assert spin_until(
        executor, lambda: sim.published['/pendulum/joint_states'] == 16 and sim._held, timeout=30.0
    )
    spin_until(executor, lambda: False, timeout=0.3)
    assert sim.published['/pendulum/joint_states'] == 16 and sim.sim.total_steps == 15
    report({t: 10 ** 6 for t in (*sim.published, '/pendulum/effort_controller/commands')})
    assert spin_until(executor, lambda: sim.finished and heard, timeout=10.0)
    assert not sim.failed and sim.sim.total_steps == 45 and sim.timeouts == 0


def test_a_paced_sim_finishes_only_once_the_recorder_holds_everything(ros_context, executor):
    sim, report, heard, _ = _paced(ros_context, executor, max_unrecorded=999)
    report({'/pendulum/joint_states': 0})
    assert spin_until(executor, lambda: sim._closing, timeout=10.0)
    report(
        {**sim.published, '/pendulum/effort_controller/commands': 0}
    )  # every message published, no command
    spin_until(executor, lambda: False, timeout=0.3)
    assert not sim.finished and not heard
    report({**sim.published, '/pendulum/effort_controller/commands': sim.heard})
    assert spin_until(executor, lambda: sim.finished and heard, timeout=10.0)
    assert not sim.failed and sim.sim.total_steps == 45
    assert (
        heard['/pendulum/joint_states'] == 48
        and heard['/pendulum/reward'] == 45
        and heard['/pendulum/episode'] == 6
    )
    assert heard['/pendulum/effort_controller/commands'] == sim.heard >= 45


def test_a_recorder_that_stops_writing_stops_a_paced_sim_with_a_failure(ros_context, executor):
    from diagnostic_msgs.msg import DiagnosticArray
    from poem_ros.nodes.runtime import latched

    sim, report, _, rec = _paced(ros_context, executor, pace_timeout=0.5)
    final: list[DiagnosticArray] = []
    rec.create_subscription(DiagnosticArray, '/sim/status', final.append, latched())
    report(dict.fromkeys(('/pendulum/joint_states', '/pendulum/reward', '/pendulum/episode',
                          '/pendulum/effort_controller/commands'), 0))  # and never more
    assert spin_until(executor, lambda: sim.finished and final, timeout=10.0)
    assert (
        sim.failed and sim.sim.total_steps == 45
    )  # all 45 steps within the 500 allowed, then no finish
    assert final[-1].status[0].message.startswith('failed: the recorder stopped writing')


def test_a_paced_sim_waits_for_the_recorder_to_match_its_publishers(ros_context, executor):
    """
    The first messages go to a recorder that has matched the sim and the commander.

    Or the sim does not start.
    """
    from poem_ros.nodes.sim import SimNode
    sim, report, heard, _ = _paced(ros_context, executor, max_unrecorded=999)
    report({'/pendulum/joint_states': 0, 'matched:/pendulum/joint_states': 1,
            'matched:/pendulum/effort_controller/commands': 0})  # the commander not matched yet
    spin_until(executor, lambda: False, timeout=0.5)
    assert sim.published['/pendulum/joint_states'] == 0 and not sim.finished
    report({'/pendulum/joint_states': 0, 'matched:/pendulum/joint_states': 1,
            'matched:/pendulum/effort_controller/commands': 1})
    assert spin_until(executor, lambda: sim.published['/pendulum/joint_states'] > 0, timeout=5.0)
    lone = SimNode(
        context=ros_context,
        node_name='lone_sim',
        parameter_overrides=params({
            **COMMON,
            'topics': {'namespace': '/other'},
            'sim': {
                'mode': 'lockstep',
                'episodes': 1,
                'min_subscribers': 0,
                'pace_by': '/nobody/status',
                'start_timeout': 0.3,
            },
        }),
    )
    executor.add_node(lone)
    assert spin_until(executor, lambda: lone.finished, timeout=5.0)
    assert lone.failed and lone.published['/other/joint_states'] == 0


def test_a_sim_awaiting_a_status_watcher_starts_only_once_one_has_matched(ros_context, executor):
    """
    A short run cannot finish before its final counts have a reader.

    ``poem demo``'s watcher once missed them.
    """
    from poem_ros.nodes.sim import SimNode
    from rclpy.node import Node
    sim = SimNode(
        context=ros_context,
        parameter_overrides=params({
            **COMMON,
            'sim': {'mode': 'realtime', 'episodes': 1, 'min_subscribers': 0,
                    'status_subscribers': 1},
        }),
    )
    executor.add_node(sim)
    spin_until(executor, lambda: False, timeout=0.5)
    assert sim.published['/pendulum/joint_states'] == 0 and not sim.finished
    watcher = Node('watcher', context=ros_context)
    counts = status_counts(watcher, '/sim/status')
    executor.add_node(watcher)
    assert spin_until(executor, lambda: sim.finished, timeout=10.0)
    assert spin_until(executor, lambda: counts.get('steps') == 15, timeout=5.0)
    assert counts['/pendulum/joint_states'] == sim.published['/pendulum/joint_states'] == 16


def test_a_realtime_sim_waiting_for_its_commander_steps_only_once_the_first_state_is_answered(
        ros_context, executor):
    """A controller that starts late (a policy server checking its actor) misses no first step."""
    from poem_ros.nodes.sim import SimNode
    from rclpy.node import Node
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Float64MultiArray
    sim = SimNode(context=ros_context, parameter_overrides=params({
        **COMMON, 'system': {'episode_steps': 15, 'dt': 0.01},
        'sim': {'mode': 'realtime', 'episodes': 1, 'min_subscribers': 0,
                'wait_for_commander': True, 'lockstep_timeout': 600.0}}))
    executor.add_node(sim)
    spin_until(executor, lambda: False, timeout=0.5)   # 50 periods: no commander, no episode
    assert sim.published['/pendulum/joint_states'] == 0
    controller = Node('late_controller', context=ros_context)
    commands = controller.create_publisher(Float64MultiArray,
                                           '/pendulum/effort_controller/commands', 10)
    executor.add_node(controller)
    assert spin_until(executor, lambda: sim.published['/pendulum/joint_states'] == 1,
                      timeout=30.0)
    spin_until(executor, lambda: False, timeout=0.5)   # the first state waits for its answer
    assert sim.published['/pendulum/joint_states'] == 1 and sim.sim.step_in_episode == 0
    answered: list[JointState] = []
    controller.create_subscription(JointState, '/pendulum/joint_states', answered.append, 50)
    commands.publish(Float64MultiArray(data=[0.5]))
    assert spin_until(executor, lambda: sim.finished, timeout=30.0)
    assert sim.heard >= 1 and sim.published['/pendulum/joint_states'] == 16
    assert all(list(m.effort) == [0.5] for m in answered if m.effort)   # every step commanded
