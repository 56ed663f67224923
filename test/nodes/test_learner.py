"""The learner: fits bags in a worker thread, reports progress, announces only finished actors."""

from __future__ import annotations

from pathlib import Path
import signal
import time

from node_helpers import exported, params
from poem_ros.bags import write_bag
from poem_ros.envs.generators import generate
from poem_ros.nodes.processes import ros_env, start_node
from poem_ros.settings import dump_parameters, load_setup
import pytest
from ros_helpers import spin_until
from tiny_lqr import LQR

TREE = {**LQR, 'mixture': {'components': [3], 'max_iter': 30}, 'guard': {'holdout_fraction': 0.0},
        'optimizer': {'iterations': 4}}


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
    node.create_subscription(
        DiagnosticArray, '/learner/progress', lambda m: got['progress'].append(m), 50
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
    assert spin_until(executor, lambda: got['policy'], timeout=120.0), 'no actor announced'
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
            timeout=120.0,
        ), proc.tail()
    finally:
        proc.stop(signal.SIGKILL)
    time.sleep(0.5)
    spin_until(executor, lambda: False, timeout=1.0)
    assert [p for p in got['policy'] if p.startswith(str(tmp_path))] == []
    assert not (tmp_path / 'runs' / 'run_0000').exists()
    assert not list((tmp_path / 'runs').glob('*/actor.pt2'))
