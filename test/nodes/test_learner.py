"""The learner: fits bags in a worker thread, reports progress, announces only finished actors."""

from __future__ import annotations

import errno
import json
import os
from pathlib import Path
import resource
import shutil
import signal
import subprocess
import sys
import time

from node_helpers import exported, params
from poem_ros.bags import read_transitions, write_bag
from poem_ros.envs.generators import generate
from poem_ros.learn.run import fit_run
from poem_ros.nodes.processes import ros_env, start_node
from poem_ros.schema import dump_parameters
from poem_ros.settings import load_setup
import pytest
from ros_helpers import spin_until
from tiny_lqr import LQR

TREE = {**LQR, 'mixture': {'components': [3], 'max_iter': 30}, 'guard': {'holdout_fraction': 0.0},
        'optimizer': {'iterations': 4}}
#: How long a fit (and a learner process's start) is waited for: a hang guard, not a deadline
#: (a busy machine takes many times longer); each wait ends at the event it waits on.
FIT_WAIT = 600.0


@pytest.fixture
def lqr_bag(tmp_path: Path) -> Path:
    cfg = load_setup(overrides=TREE)
    write_bag(tmp_path / 'bag', generate(cfg, episodes=20, steps=10, seed=0), cfg)
    return tmp_path / 'bag'


def _listener(ros_context, executor):
    from diagnostic_msgs.msg import DiagnosticArray
    from poem_ros.nodes.runtime import latched
    from rclpy.node import Node
    from std_msgs.msg import String
    node = Node('listener', context=ros_context)
    got = {'policy': [], 'progress': []}
    node.create_subscription(
        String, '/learner/policy', lambda m: got['policy'].append(m.data), latched()
    )
    history = latched()
    history.depth = 50  # transient local: a status published before matching is heard too
    node.create_subscription(
        DiagnosticArray, '/learner/progress', lambda m: got['progress'].append(m), history
    )
    executor.add_node(node)
    return got


def test_fits_in_a_thread_reports_progress_and_announces(ros_context, executor, lqr_bag, tmp_path):
    from poem_ros.nodes.learner import LearnerNode
    from std_srvs.srv import Trigger
    got = _listener(ros_context, executor)
    learner = LearnerNode(context=ros_context, parameter_overrides=params(
        {**TREE, 'learner': {'bag_dir': str(lqr_bag.parent), 'out_dir': str(tmp_path / 'runs'),
                             'learn_on_start': False}}))
    executor.add_node(learner)
    client = learner.create_client(Trigger, '/learner/learn')
    future = client.call_async(Trigger.Request())
    assert spin_until(executor, future.done, timeout=10.0) and future.result().success
    assert spin_until(executor, lambda: got['policy'], timeout=FIT_WAIT), 'no actor announced'
    actor = Path(got['policy'][0])
    assert actor == (tmp_path / 'runs' / 'run_0000' / 'actor.pt2').resolve() and actor.is_file()
    exported(actor)
    iterations = [
        s.values for m in got['progress'] for s in m.status if s.message.startswith('iteration')
    ]
    assert len(iterations) == 4 and {kv.key for kv in iterations[0]} >= {
        'iteration',
        'j_hat',
        'grad_norm',
    }
    again = client.call_async(Trigger.Request())
    assert spin_until(executor, again.done, timeout=10.0)


def _heard(got, level):
    """Return the messages of this level heard on ~/progress."""
    return [s.message for m in got['progress'] for s in m.status if s.level == level]


def _errors(got):
    """Return the ERROR messages heard on ~/progress."""
    from diagnostic_msgs.msg import DiagnosticStatus
    return _heard(got, DiagnosticStatus.ERROR)


def _learn(executor, learner):
    """Call ~/learn once; return the response."""
    from std_srvs.srv import Trigger
    client = learner.create_client(Trigger, '/learner/learn')
    future = client.call_async(Trigger.Request())
    assert spin_until(executor, future.done, timeout=10.0)
    return future.result()


def _limit_file_size(limit: int):
    """Return a preexec_fn: files of the child may grow to ``limit`` bytes (SIGXFSZ ignored)."""
    def limit_it() -> None:
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
        resource.setrlimit(resource.RLIMIT_FSIZE, (limit, resource.RLIM_INFINITY))
    return limit_it


@pytest.mark.slow
def test_an_actor_the_disk_cannot_take_fails_in_one_line_and_the_node_stays_up(
    ros_context, executor, lqr_bag, tmp_path
):
    """
    A real write failure inside the actor export (torch's zip writer) is no native abort.

    Every file written before actor.pt2 (9.5 kB) fits under the child's 8 kB file-size limit
    (RLIMIT_FSIZE: like a disk that fills up during the export); once lifted, ~/learn fits again.
    """
    runs = tmp_path / 'runs'
    cfg = load_setup(overrides={**TREE, 'learner': {'bags': [str(lqr_bag)], 'out_dir': str(runs)}})
    (tmp_path / 'p.yaml').write_text(dump_parameters(cfg))
    got = _listener(ros_context, executor)
    log = tmp_path / 'learner.log'
    with open(log, 'wb') as fh:
        proc = subprocess.Popen(
            [sys.executable, '-m', 'poem_ros.nodes.learner', '--ros-args', '--params-file',
             str(tmp_path / 'p.yaml')],
            stdout=fh, stderr=subprocess.STDOUT, env=ros_env(), preexec_fn=_limit_file_size(8000),
        )
    try:
        assert spin_until(executor, lambda: _errors(got) or proc.poll() is not None,
                          timeout=FIT_WAIT), log.read_text()
        spin_until(executor, lambda: False, timeout=1.0)
        assert proc.poll() is None, f'the learner died ({proc.returncode}): {log.read_text()}'
        assert _errors(got) == [
            f"fit failed: cannot write the run into {runs}: a file exceeds the process's file-size"
            ' limit, ulimit -f (File too large, actor.pt2); what was written stays in'
            f' {runs / "run_0000.partial"}'
        ]
        assert sum('fit failed' in line for line in log.read_text().splitlines()) == 1
        assert not list(runs.rglob('actor.pt2')) and not list(runs.rglob('.actor.pt2.*'))
        resource.prlimit(proc.pid, resource.RLIMIT_FSIZE,
                         (resource.RLIM_INFINITY, resource.RLIM_INFINITY))
        from rclpy.node import Node
        from std_srvs.srv import Trigger
        caller = Node('caller', context=ros_context)
        executor.add_node(caller)
        client = caller.create_client(Trigger, '/learner/learn')
        assert spin_until(executor, lambda: client.service_is_ready(), timeout=10.0)
        future = client.call_async(Trigger.Request())
        assert spin_until(executor, future.done, timeout=10.0) and future.result().success
        assert spin_until(executor, lambda: got['policy'], timeout=FIT_WAIT), log.read_text()
        assert Path(got['policy'][-1]) == (runs / 'run_0001' / 'actor.pt2').resolve()
        assert (runs / 'run_0000.partial' / 'config.yaml').is_file()  # the failed one is kept
    finally:
        proc.send_signal(signal.SIGINT)
        proc.wait(timeout=30.0)
    assert proc.returncode == 0, log.read_text()


@pytest.mark.parametrize('call, code, cause', [
    ('write_bytes', errno.ENOSPC, 'the disk is full (No space left on device'),
    ('mkdir', errno.EROFS, 'the file system is read-only (Read-only file system'),
])
def test_a_full_or_read_only_out_dir_is_one_line_and_learn_works_once_it_has_room(
    ros_context, executor, lqr_bag, tmp_path, monkeypatch, call, code, cause
):
    """The disk refuses the run's first write (a full disk) or its directory (read-only)."""
    from poem_ros.nodes.learner import LearnerNode
    runs = tmp_path / 'runs'
    real = getattr(Path, call)

    def refused(self, *args, **kwargs):
        if self == runs or runs in self.parents:
            raise OSError(code, os.strerror(code), str(self))
        return real(self, *args, **kwargs)

    monkeypatch.setattr(Path, call, refused)
    got = _listener(ros_context, executor)
    learner = LearnerNode(context=ros_context, parameter_overrides=params(
        {**TREE, 'learner': {'bags': [str(lqr_bag)], 'out_dir': str(runs)}}))
    executor.add_node(learner)
    assert spin_until(executor, lambda: _errors(got), timeout=FIT_WAIT)
    assert learner.wait(30.0) and learner.failures == 1
    [error] = _errors(got)
    assert error.startswith(f'fit failed: cannot write the run into {runs}: {cause}')
    assert '\n' not in error
    monkeypatch.undo()
    response = _learn(executor, learner)
    assert response.success, response.message
    assert spin_until(executor, lambda: got['policy'], timeout=FIT_WAIT), 'no actor announced'
    assert Path(got['policy'][0]).is_file()


def test_a_second_fit_reads_the_bag_from_the_cache_and_a_changed_bag_again(
    ros_context, executor, lqr_bag, tmp_path, monkeypatch, caplog
):
    """learner.cache (default out_dir/bag-cache) keeps the transitions; stale ones are not used."""
    from poem_ros.bags import reader
    from poem_ros.nodes.learner import LearnerNode
    runs = tmp_path / 'runs'
    got = _listener(ros_context, executor)
    learner = LearnerNode(context=ros_context, parameter_overrides=params(
        {**TREE, 'learner': {'bags': [str(lqr_bag)], 'out_dir': str(runs)}}))
    executor.add_node(learner)
    assert spin_until(executor, lambda: got['policy'], timeout=FIT_WAIT), 'no actor announced'
    assert learner.wait(30.0) and len(list((runs / 'bag-cache').glob('*.arrow'))) == 1

    def unread(*_, **__):
        raise AssertionError('the bag was read')

    with monkeypatch.context() as m:
        m.setattr(reader, '_load', unread)  # the second fit's transitions come from the cache
        assert _learn(executor, learner).success
        two = spin_until(executor, lambda: len(got['policy']) == 2, timeout=FIT_WAIT)
        assert two, _errors(got)
        assert learner.wait(30.0) and not _errors(got)
    cfg = load_setup(overrides=TREE)
    other = generate(cfg, episodes=12, steps=10, seed=5)
    shutil.rmtree(lqr_bag)
    write_bag(lqr_bag, other, cfg)
    with caplog.at_level('WARNING'):
        assert _learn(executor, learner).success
        three = spin_until(executor, lambda: len(got['policy']) == 3, timeout=FIT_WAIT)
        assert three, _errors(got)
        assert learner.wait(30.0)
    refused = [r.getMessage() for r in caplog.records if 'not used' in r.getMessage()]
    assert len(refused) == 1 and 'other bag contents or settings' in refused[0]
    summary = json.loads((runs / 'run_0002' / 'summary.json').read_text())
    assert summary['transitions'] == len(read_transitions([lqr_bag], cfg))


def _interrupted(cfg, bag: Path, out: Path, seed: int) -> None:
    """Leave OUT.partial with a checkpoint, as a learner stopped mid-fit does."""
    calls = {'n': 0}

    def stop() -> bool:
        calls['n'] += 1
        return calls['n'] > 4

    data = read_transitions([bag], cfg)
    with pytest.raises(InterruptedError):
        fit_run(cfg, data, out, seed, should_stop=stop)
    assert (out.with_name(out.name + '.partial') / 'checkpoint.pt').is_file()


def test_a_restarted_learner_names_unfinished_runs_and_resumes_its_own(
    ros_context, executor, lqr_bag, tmp_path
):
    """run_0000.partial is of this very fit (resumed), run_0001.partial of another seed (left)."""
    from poem_ros.nodes.learner import LearnerNode
    runs = tmp_path / 'runs'
    tree = {**TREE, 'optimizer': {'iterations': 6, 'checkpoint_every': 2},
            'learner': {'bags': [str(lqr_bag)], 'out_dir': str(runs)}}
    cfg = load_setup(overrides=tree)
    _interrupted(cfg, lqr_bag, runs / 'run_0000', seed=0)
    _interrupted(cfg, lqr_bag, runs / 'run_0001', seed=1)
    other = sorted(p.name for p in (runs / 'run_0001.partial').iterdir())
    got = _listener(ros_context, executor)
    learner = LearnerNode(context=ros_context, parameter_overrides=params(tree))
    executor.add_node(learner)
    assert spin_until(executor, lambda: got['policy'], timeout=FIT_WAIT), 'no actor announced'
    assert Path(got['policy'][0]) == (runs / 'run_0000' / 'actor.pt2').resolve()
    from diagnostic_msgs.msg import DiagnosticStatus
    named = _heard(got, DiagnosticStatus.WARN)
    assert named == [
        f'2 unfinished run(s) in {runs}: {runs / "run_0000.partial"} (checkpoint of iteration 4);'
        f' {runs / "run_0001.partial"} (checkpoint of iteration 4)'
    ]
    rows = [json.loads(line)
            for line in (runs / 'run_0000' / 'metrics.jsonl').read_text().splitlines()]
    assert [r['iteration'] for r in rows] == list(range(6))
    assert sorted(p.name for p in (runs / 'run_0001.partial').iterdir()) == other
    assert sorted(p.name for p in runs.iterdir()) == ['bag-cache', 'run_0000', 'run_0001.partial']


@pytest.mark.slow
def test_killed_mid_fit_announces_nothing(ros_context, executor, lqr_bag, tmp_path):
    cfg = load_setup(
        overrides={
            **TREE,
            'optimizer': {'iterations': 100000},
            'learner': {'bags': [str(lqr_bag)], 'out_dir': str(tmp_path / 'runs')},
        }
    )
    (tmp_path / 'p.yaml').write_text(dump_parameters(cfg))
    got = _listener(ros_context, executor)
    proc = start_node('learner', tmp_path / 'p.yaml', tmp_path / 'logs', env=ros_env())
    partial = tmp_path / 'runs' / 'run_0000.partial' / 'metrics.jsonl'
    try:
        assert spin_until(
            executor,
            lambda: got['progress'] and partial.is_file() and partial.stat().st_size,
            timeout=FIT_WAIT,
        ), proc.tail()
    finally:
        proc.stop(signal.SIGKILL)
    time.sleep(0.5)
    spin_until(executor, lambda: False, timeout=1.0)
    assert [p for p in got['policy'] if p.startswith(str(tmp_path))] == []
    assert not (tmp_path / 'runs' / 'run_0000').exists()
    assert not list((tmp_path / 'runs').glob('*/actor.pt2'))
    from poem_ros.nodes.learner import LearnerNode
    restarted = LearnerNode(context=ros_context, parameter_overrides=params(
        {**TREE, 'learner': {'bags': [str(lqr_bag)], 'out_dir': str(tmp_path / 'runs'),
                             'learn_on_start': False}}))
    executor.add_node(restarted)
    assert spin_until(executor, lambda: any(
        s.message.startswith(f'1 unfinished run(s) in {tmp_path / "runs"}:')
        for m in got['progress'] for s in m.status), timeout=10.0)


def test_a_signing_key_is_checked_when_the_learner_starts(ros_context, tmp_path: Path) -> None:
    """A short key, or one inside out_dir, stops the node at start in one line."""
    from poem_ros.errors import ConfigError
    from poem_ros.nodes.learner import LearnerNode
    runs = tmp_path / 'runs'
    runs.mkdir()
    for key, words in ((tmp_path / 'short.key', 'at least 16'), (runs / 'in.key', 'inside')):
        key.write_bytes(b'k' * (8 if 'short' in key.name else 32))
        with pytest.raises(ConfigError, match=words):
            LearnerNode(context=ros_context, parameter_overrides=params(
                {'learner': {'out_dir': str(runs), 'signing_key': str(key)}}))
