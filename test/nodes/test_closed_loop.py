"""
Closed loop over topics equals the offline evaluation of the same actor.pt2 (lock step).

In-process (sim + policy server + recorder in one executor) and as separate node processes
(`poem demo` at a tiny size: collection, learner, policy server, deployment).
"""

from __future__ import annotations

import json
from pathlib import Path
import subprocess
import sys

from node_helpers import params, PATIENT
from poem_ros.schema import dump_parameters
from poem_ros.settings import load_setup
import pytest
from ros_helpers import spin_until

TINY = {
    'gamma': 0.95,
    'data': {'grid': [8, 8, 3]},
    'mixture': {'components': [4], 'max_iter': 30},
    'guard': {'holdout_fraction': 0.0},
    'policy': {'hidden': [8]},
    'optimizer': {'iterations': 3},
    'evaluate': {'steps': 40, 'gym_episodes': 2, 'gym_steps': 20},
}


@pytest.fixture(scope='module')
def tiny_run(tmp_path_factory) -> Path:
    """Return a finished pendulum run fitted to an 8 x 8 x 3 grid."""
    from poem_ros.envs.generators import generate
    from poem_ros.learn.run import fit_run
    cfg = load_setup(overrides=TINY)
    out = tmp_path_factory.mktemp('run') / 'run'
    fit_run(cfg, generate(cfg, grid=[8, 8, 3]), out, seed=0)
    return out


@pytest.mark.parametrize('command_type', ['multiarray', 'trajectory'])
def test_in_process_closed_loop_equals_offline_evaluation(
    ros_context, executor, tiny_run, tmp_path, command_type
):
    from poem_ros.nodes.demo import closed_loop_returns
    from poem_ros.nodes.policy_server import PolicyServerNode
    from poem_ros.nodes.recorder import RecorderNode
    from poem_ros.nodes.sim import SimNode
    from poem_ros.report.evaluation import evaluate_run

    tree = {
        **TINY,
        'system': {'episode_steps': 40},
        'recorder': {'out': str(tmp_path / 'bags')},
        # lock step waits for each answer however long a busy machine takes (a timed-out step
        # holds the last command, and the return is no longer the offline one)
        'sim': {'mode': 'lockstep', 'episodes': 1, 'min_subscribers': 2,
                'lockstep_timeout': 3600.0},
        'policy_server': {'actor': str(tiny_run / 'actor.pt2'), **PATIENT},
        'topics': {'command_type': command_type},
    }
    sim = SimNode(context=ros_context, parameter_overrides=params(tree))
    server = PolicyServerNode(context=ros_context, parameter_overrides=params(tree))
    rec = RecorderNode(context=ros_context, parameter_overrides=params(tree))
    for node in (sim, server, rec):
        executor.add_node(node)
    assert spin_until(executor, lambda: sim.finished, timeout=60.0)
    assert spin_until(executor, lambda: rec.totals['/pendulum/episode'] >= 2, timeout=5.0)
    rec.close()
    cfg = load_setup(overrides=tree)
    over_topics = closed_loop_returns([tmp_path / 'bags' / 'bag_0000'], cfg)
    offline = evaluate_run(tiny_run, cfg)['hanging_down_40']
    assert len(over_topics) == 1 and sim.timeouts == 0 and server.answered == 41
    assert over_topics[0] == pytest.approx(offline, abs=1e-6)
    from poem_ros.bags.reader import bag_info

    commands = bag_info(tmp_path / 'bags' / 'bag_0000', cfg)['topics'][
        '/pendulum/effort_controller/commands'
    ]
    assert commands['type'] == {'multiarray': 'std_msgs/msg/Float64MultiArray',
                                'trajectory': 'trajectory_msgs/msg/JointTrajectory'}[command_type]


@pytest.mark.slow
def test_demo_as_node_processes_agrees_with_offline(tmp_path):
    cfg_file = tmp_path / 'tiny.yaml'
    cfg_file.write_text(dump_parameters(load_setup(overrides=TINY)))
    proc = subprocess.run(
        [
            sys.executable,
            '-m',
            'poem_ros.cli.main',
            'demo',
            '--config',
            str(cfg_file),
            '--out',
            str(tmp_path / 'demo'),
            '--json',
            '--timeout',
            '300',
        ],
        capture_output=True,
        text=True,
        timeout=600,
        stdin=subprocess.DEVNULL,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    result = json.loads(proc.stdout)
    assert result['transitions'] == 8 * 8 * 3 and result['data'] == 'grid'
    assert result['closed_loop']['hanging_down_40'] == pytest.approx(
        result['offline']['hanging_down_40'], abs=1e-6
    )
    assert result['exit_status'] == {'recorder': 0, 'policy_server': 0, 'learner': 0}
    assert (tmp_path / 'demo' / 'runs' / 'run_0000' / 'actor.pt2').is_file()
