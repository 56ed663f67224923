"""
The recorder: every message received is in the bag after SIGINT or SIGTERM.

Bags split at episode starts; nothing half-written carries a bag's name.
"""

from __future__ import annotations

import signal
import time

from node_helpers import params, status_counts, until_started
import numpy as np
from poem_ros.bags import bag_info, read_bag
from poem_ros.nodes.processes import ros_env, start_node
from poem_ros.schema import dump_parameters
from poem_ros.settings import load_setup, setup_from_tree
import pytest
from rclpy.executors import SingleThreadedExecutor
from ros_helpers import spin_until


def _publisher(ros_context):
    from poem_ros.nodes.runtime import reliable, stamp
    from rclpy.node import Node
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Float64, Int64MultiArray
    node = Node('feeder', context=ros_context)
    written = status_counts(node, '/recorder/status')
    pubs = {'js': node.create_publisher(JointState, '/pendulum/joint_states', reliable(1000)),
            'r': node.create_publisher(Float64, '/pendulum/reward', reliable(1000)),
            'e': node.create_publisher(Int64MultiArray, '/pendulum/episode', reliable(1000))}

    def state(ep: int, k: int, effort: list[float]) -> JointState:
        msg = JointState(
            name=['pendulum_joint'], position=[0.1 * k], velocity=[0.0], effort=effort
        )
        msg.header.stamp = stamp((ep * 100 + k) * 50_000_000)
        return msg

    def episode(ep: int, steps: int) -> None:
        pubs['js'].publish(state(ep, 0, []))
        pubs['e'].publish(Int64MultiArray(data=[ep, 0]))
        for k in range(steps):
            pubs['r'].publish(Float64(data=-float(k)))
            pubs['js'].publish(state(ep, k + 1, [0.5]))
        pubs['e'].publish(Int64MultiArray(data=[ep, 2]))
    return node, pubs, episode, written


def _recorder_process(ros_context, executor, tmp_path, **recorder):
    """
    Return a recorder process into tmp_path/bags and a feeder it has matched.

    The feeder is in-process; the recorder has matched its publishers.
    """
    cfg = load_setup(overrides={'recorder': {'out': str(tmp_path / 'bags'), **recorder}})
    (tmp_path / 'p.yaml').write_text(dump_parameters(cfg))
    proc = start_node('recorder', tmp_path / 'p.yaml', tmp_path / 'logs', env=ros_env())
    node, pubs, episode, written = _publisher(ros_context)
    executor.add_node(node)
    return cfg, proc, pubs, episode, written


@pytest.mark.parametrize('sig', [signal.SIGINT, signal.SIGTERM])
def test_signal_closes_the_bag_with_every_message_received(ros_context, executor, tmp_path, sig):
    cfg, proc, pubs, episode, written = _recorder_process(
        ros_context, executor, tmp_path, report_every_s=0.2
    )
    try:
        assert until_started(
            executor, proc, lambda: all(p.get_subscription_count() for p in pubs.values())
        ), proc.tail()
        for ep in range(5):
            episode(ep, 20)
        assert spin_until(
            executor,
            lambda: sum(
                written.get(f'/pendulum/{t}', 0) for t in ('joint_states', 'reward', 'episode')
            )
            == 215,
            timeout=30.0,
        )
    finally:
        rc = proc.stop(sig)
    assert rc == 0, proc.tail()
    bag = tmp_path / 'bags' / 'bag_0000'
    info = bag_info(bag, cfg)
    counts = {t: v['count'] for t, v in info['topics'].items()}
    assert counts == {
        '/pendulum/joint_states': 105,
        '/pendulum/reward': 100,
        '/pendulum/episode': 10,
        '/pendulum/effort_controller/commands': 0,
    }
    assert 'recorder stopped: 215 message(s)' in proc.log.read_text()
    tr, problems = read_bag(bag, cfg)
    assert problems == [] and len(tr) == 100 and tr.truncated.sum() == 5
    assert not list((tmp_path / 'bags').glob('*.partial'))


def test_split_by_size_starts_new_bags_at_episode_starts(ros_context, executor, tmp_path):
    from poem_ros.nodes.recorder import RecorderNode

    tree = {
        'recorder': {'out': str(tmp_path / 'bags'), 'split_size_mb': 0.002, 'compression': 'file'}
    }
    rec = RecorderNode(context=ros_context, parameter_overrides=params(tree))
    node, pubs, episode, _ = _publisher(ros_context)
    executor.add_node(rec)
    executor.add_node(node)
    assert spin_until(
        executor, lambda: all(p.get_subscription_count() for p in pubs.values()), timeout=10.0
    )
    for ep in range(6):  # each episode recorded before the next is sent, however slowly
        episode(ep, 10)
        assert spin_until(
            executor, lambda: sum(rec.totals.values()) == 23 * (ep + 1), timeout=30.0
        )
    rec.close()
    bags = sorted((tmp_path / 'bags').iterdir())
    assert len(bags) >= 2 and [b.name for b in bags][:2] == ['bag_0000', 'bag_0001']
    cfg = setup_from_tree(tree)
    parts = [read_bag(b, cfg) for b in bags]
    assert all(problems == [] for _, problems in parts)
    assert sum(len(tr) for tr, _ in parts) == 60
    assert all(
        np.all(tr.truncated == np.r_[tr.episodes[1:] != tr.episodes[:-1], True]) for tr, _ in parts
    )


@pytest.mark.parametrize('storage', ['mcap', 'sqlite3'])
def test_a_full_disk_stops_the_recorder_cleanly_and_keeps_what_it_wrote(
    ros_context, executor, tmp_path, storage
):
    """
    ENOSPC is not a traceback that deletes the staging directory.

    sqlite3's 'database or disk is full': one line, status 1, every file kept, and what was
    committed before it recoverable.
    """
    import subprocess

    from poem_ros.bags.recover import recover_bag
    from poem_ros.nodes.recorder import RecorderNode
    from poem_ros.nodes.runtime import reliable, stamp
    from rclpy.node import Node
    from sensor_msgs.msg import JointState
    disk = tmp_path / 'disk'
    disk.mkdir()
    if subprocess.run(
        ['mount', '-t', 'tmpfs', '-o', 'size=2m', 'tmpfs', str(disk)], capture_output=True
    ).returncode:
        pytest.skip('mounting a 2 MB tmpfs needs root')
    try:
        rec = RecorderNode(context=ros_context, parameter_overrides=params(
            {'recorder': {'out': str(disk / 'bags'), 'storage': storage, 'flush_every_s': 0.05}}))
        feeder = Node('big_feeder', context=ros_context)
        pub = feeder.create_publisher(JointState, '/pendulum/joint_states', reliable(1000))
        executor.add_node(rec)
        executor.add_node(feeder)
        assert spin_until(executor, lambda: pub.get_subscription_count() > 0, timeout=10.0)
        names = [f'joint_{i:03d}' for i in range(300)]
        for k in range(1500):  # about 10 kB a message: 15 MB into a 2 MB disk
            msg = JointState(name=names, position=[0.1 * k] * 300, velocity=[0.0] * 300)
            msg.header.stamp = stamp(k * 1_000_000)
            pub.publish(msg)
            if k % 50 == 0:
                spin_until(executor, lambda: rec.finished, timeout=0.05)
            if rec.finished:
                break
        assert spin_until(executor, lambda: rec.finished, timeout=20.0)
        assert rec.failed and rec.writer is None
        kept = [p for p in (disk / 'bags').rglob('*') if p.is_file()]
        assert (
            kept and sum(p.stat().st_size for p in kept) > 1_000_000
        )  # the chunks written before ENOSPC
        assert (disk / 'bags' / 'bag_0000.partial').is_dir()
        rec.close()
        report = recover_bag(disk / 'bags' / 'bag_0000.partial', tmp_path / 'recovered')
        assert report['messages']['/pendulum/joint_states'] >= 50
    finally:
        subprocess.run(['umount', '-l', str(disk)], capture_output=True)


@pytest.mark.slow
@pytest.mark.parametrize('storage', ['mcap', 'sqlite3'])
def test_sigkill_loses_at_most_what_came_after_the_last_flush(
    ros_context, executor, tmp_path, storage
):
    """
    A recorder killed with SIGKILL leaves whole chunks (mcap) or committed rows (sqlite3).

    `poem bag recover` gets every message flushed, and leaves the killed bag as it was.
    """
    from poem_ros.bags.recover import recover_bag

    cfg, proc, pubs, episode, written = _recorder_process(
        ros_context, executor, tmp_path, flush_every_s=0.2, storage=storage
    )
    try:
        assert until_started(
            executor, proc, lambda: all(p.get_subscription_count() for p in pubs.values())
        ), proc.tail()
        for ep in range(120):  # 120 x 43 = 5160 messages
            episode(ep, 20)
            spin_until(executor, lambda: False, timeout=0.01)
        assert spin_until(executor, lambda: written.get('/pendulum/episode') == 240, timeout=30.0)
        # twenty flush periods after the last write: on a busy machine a late timer still runs
        spin_until(executor, lambda: False, timeout=4.0)
    finally:
        rc = proc.stop(signal.SIGKILL)
    assert rc != 0
    staging = tmp_path / 'bags' / 'bag_0000.partial'
    assert staging.is_dir() and not (tmp_path / 'bags' / 'bag_0000').exists()
    before = {p: p.read_bytes() for p in staging.rglob('*') if p.is_file()}
    report = recover_bag(staging, tmp_path / 'recovered')
    assert sum(report['messages'].values()) == 120 * 43, report
    assert {p: p.read_bytes() for p in staging.rglob('*') if p.is_file()} == before
    tr, _ = read_bag(tmp_path / 'recovered', cfg)
    assert len(tr) == 120 * 20


def test_a_stop_writes_what_was_received_before_it_and_nothing_after(
    ros_context, executor, tmp_path
):
    """
    The first stop request drains the queue a busy recorder holds.

    Every message received before it is written, the ones received after it are not, and then the
    recorder finishes.
    """
    from poem_ros.nodes.recorder import RecorderNode

    rec = RecorderNode(
        context=ros_context,
        parameter_overrides=params({'recorder': {'out': str(tmp_path / 'bags')}}),
    )
    node, pubs, episode, _ = _publisher(ros_context)
    executor.add_node(node)
    probe = SingleThreadedExecutor(context=ros_context)
    probe.add_node(rec)
    assert spin_until(
        executor, lambda: all(p.get_subscription_count() for p in pubs.values()), timeout=10.0
    )
    for ep in range(3):
        episode(ep, 20)  # queued: the recorder's executor has not spun yet
    time.sleep(1.0)  # delivered into its queue, on a busy machine too
    rec.request_stop('test')
    time.sleep(0.01)
    episode(3, 20)  # received after the stop
    assert spin_until(probe, lambda: rec.finished, timeout=10.0)
    assert rec.totals == {'/pendulum/joint_states': 63, '/pendulum/effort_controller/commands': 0,
                          '/pendulum/reward': 60, '/pendulum/episode': 6}
    probe.remove_node(rec)
    probe.shutdown(timeout_sec=1.0)
    rec.close()
    rec.destroy_node()


def test_the_split_duration_counts_from_a_bags_first_message_not_from_its_opening(
    ros_context, executor, tmp_path
):
    """
    A recorder slow to get its first message does not split it off its episode.

    One that waited longer than split_duration_s for its first message (a deploy phase whose
    learner is slow) does not split its first episode off after one message.
    """
    from poem_ros.nodes.recorder import RecorderNode
    rec = RecorderNode(context=ros_context, parameter_overrides=params(
        {'recorder': {'out': str(tmp_path / 'bags'), 'split_duration_s': 0.5}}))
    node, pubs, episode, _ = _publisher(ros_context)
    executor.add_node(rec)
    executor.add_node(node)
    assert spin_until(
        executor, lambda: all(p.get_subscription_count() for p in pubs.values()), timeout=10.0
    )
    spin_until(executor, lambda: False, timeout=1.0)  # longer than the split duration
    episode(0, 20)
    episode(1, 20)
    assert spin_until(executor, lambda: sum(rec.totals.values()) == 86, timeout=5.0)
    rec.close()
    assert [b.name for b in sorted((tmp_path / 'bags').iterdir())] == ['bag_0000']
    assert bag_info(tmp_path / 'bags' / 'bag_0000', setup_from_tree({}))['transitions'] == 40
