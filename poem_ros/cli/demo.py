"""`poem demo`: the whole product as separate node processes, judged on what the robot did.

1. collect: sim + behaviour + recorder → ``OUT/bags/bag_0000``: ``--data grid`` (default) cycles
   the sim through the thesis's 50 × 50 lattice of start states for one step each while the
   behaviour sweeps the torques {-2, 0, 2}; ``--data random`` runs ``--episodes`` episodes of
   ``--steps`` random torques from uniform starts over the whole state box;
2. learn and deploy: learner (fits the bag, announces the actor) + policy server (loads it) +
   recorder + sim from hanging down for ``evaluate.steps`` steps → ``OUT/deploy/bag_0000``;
3. judge: the closed-loop return computed from the deployed run's recorded joint_states, beside
   the offline ``poem evaluate`` of the same actor.pt2.
The sim runs in lock step by default (each step waits for the answer: deterministic, faster than
real time); ``--realtime`` runs it on its 1/dt timer instead.
"""

from __future__ import annotations

import json
import os
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np

from poem_ros.bags import read_transitions
from poem_ros.envs.systems import make_system
from poem_ros.errors import DemoError
from poem_ros.nodes.processes import NodeProcess, ros_env, start_node, stop_all
from poem_ros.settings import Setup, dump_parameters, load_setup, packaged_config

__all__ = ['DemoError', 'run_demo', 'closed_loop_returns', 'ProgressWatch', 'collect_settings', 'demo_config']


class ProgressWatch:
    """The learner's ``~/progress`` heard in this process: how the demo learns that a fit failed.

    A node of its own (own rclpy Context, spun in a thread) on the children's domain; the learner publishes its
    progress transient-local, so the last status reaches it however late it joins.
    """

    def __init__(self, env: dict[str, str], topic: str = '/learner/progress') -> None:
        """Join the children's ROS domain and subscribe."""
        import rclpy
        from diagnostic_msgs.msg import DiagnosticArray
        from rclpy.context import Context
        from rclpy.executors import SingleThreadedExecutor

        from poem_ros.nodes.runtime import latched
        for key in ('ROS_DOMAIN_ID', 'ROS_AUTOMATIC_DISCOVERY_RANGE'):
            os.environ[key] = env[key]
        self.failure: str | None = None
        self.context = Context()
        rclpy.init(context=self.context)
        self.node = rclpy.create_node('poem_demo', context=self.context)
        self.node.create_subscription(DiagnosticArray, topic, self._on_progress, latched())
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self.thread = threading.Thread(target=self._spin, name='poem-demo-progress', daemon=True)
        self.thread.start()

    def _on_progress(self, msg: Any) -> None:
        """Keep the message of an ERROR status."""
        from diagnostic_msgs.msg import DiagnosticStatus
        for status in msg.status:
            if status.level == DiagnosticStatus.ERROR:
                self.failure = status.message

    def _spin(self) -> None:
        """Spin until closed."""
        while self.context.ok():
            try:
                self.executor.spin_once(timeout_sec=0.1)
            except Exception:  # noqa: BLE001 - the context can shut down between ok() and the wait
                if self.context.ok():
                    raise
                break

    def close(self) -> None:
        """Stop spinning and leave the graph."""
        import rclpy
        self.executor.remove_node(self.node)
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.context)
        self.thread.join(timeout=5.0)
        self.executor.shutdown(timeout_sec=1.0)


def _params(cfg: Setup, over: dict[str, Any], path: Path) -> Path:
    """Write the config with overrides as a ROS parameter file."""
    path.write_text(dump_parameters(cfg.override(over)))
    return path


def _wait(proc: NodeProcess, others: list[NodeProcess], timeout: float, what: str,
          watch: ProgressWatch | None = None) -> None:
    """Wait for ``proc`` to exit 0 while the others keep running and the learner reports no failed fit; raise
    naming the culprit's log."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        rc = proc.wait(0.2)
        if rc is not None:
            if rc != 0:
                raise DemoError(f'{what}: {proc.name} exited with status {rc}; see {proc.log}:\n{proc.tail()}')
            return
        if watch is not None and watch.failure is not None:
            raise DemoError(f'{what}: the learner reported on ~/progress: {watch.failure} (log: {logs_of(others)})')
        dead = [p for p in others if not p.running()]
        if dead:
            raise DemoError(f'{what}: {dead[0].name} exited early (status {dead[0].popen.returncode}); '
                            f'see {dead[0].log}:\n{dead[0].tail()}')
    raise DemoError(f'{what}: {proc.name} did not finish within {timeout:.0f} s; see {proc.log}:\n{proc.tail()}')


def logs_of(procs: list[NodeProcess]) -> str:
    """The directory holding these processes' logs."""
    return str(procs[0].log.parent) if procs else ''


def closed_loop_returns(bags: list[Path], cfg: Setup) -> list[float]:
    """Undiscounted return of each recorded episode, with rewards recomputed from the recorded
    joint_states (state and applied effort) by the configured reward function."""
    data = read_transitions(bags, cfg)
    rewards = make_system(cfg).bag_reward(cfg)(data.states, data.actions)
    return [float(rewards[data.episodes == e].sum()) for e in np.unique(data.episodes)]


def collect_settings(cfg: Setup, data: str, episodes: int, steps: int, seed: int) -> dict[str, Any]:
    """Config overrides of the collection phase: 'grid' cycles the sim through the data.grid
    lattice of start states, one step each, while the behaviour sweeps the action levels (the
    thesis's grid, logged over topics); 'random' runs random actions from uniform starts over the
    whole state box (the pendulum's: every angle, ±max_speed); a system without a grid always logs random data."""
    system = make_system(cfg)
    if data == 'grid' and system.grid_data:
        grid = [int(g) for g in cfg.data.grid]
        states = system.grid(tuple(grid)).states
        return {'system': {'episode_steps': 1}, 'behavior': {'kind': 'sweep', 'levels': grid[2]},
                'initial_state': {'kind': 'fixed', 'value': states.reshape(-1).tolist()},
                'sim': {'episodes': len(states)}}
    low, high = system.state_box(cfg)
    return {'system': {'episode_steps': steps}, 'behavior': {'kind': 'random', 'seed': seed},
            'initial_state': {'kind': 'uniform', 'low': low.tolist(), 'high': high.tolist()},
            'sim': {'episodes': episodes}}


def run_demo(cfg: Setup, out: Path, data: str, episodes: int, steps: int, seed: int,
             realtime: bool = False, timeout: float = 1800.0, log=print) -> dict[str, Any]:
    """Run the three phases in ``out`` and return the closed-loop and offline figures."""
    from poem_ros.report.evaluation import evaluate_run
    out.mkdir(parents=True, exist_ok=True)
    env, logs = ros_env(), out / 'logs'
    mode = 'realtime' if realtime else 'lockstep'
    over = collect_settings(cfg, data, episodes, steps, seed)
    collect = _params(cfg, {**over,
                            'sim': {**over['sim'], 'mode': mode, 'seed': seed, 'min_subscribers': 2,
                                    'start_timeout': 120.0},
                            'recorder': {'out': str(out / 'bags')}}, out / 'collect.yaml')
    t0 = time.monotonic()
    log(f"demo: collecting {over['sim']['episodes']} episode(s) of {over['system']['episode_steps']} step(s) "
        f"({over['behavior']['kind']} behaviour, {mode}) into {out / 'bags'}")
    procs = [start_node(n, collect, logs / 'collect', env=env) for n in ('recorder', 'behaviour')]
    sim = start_node('sim', collect, logs / 'collect', env=env)
    try:
        _wait(sim, procs, timeout, 'collect')
    finally:
        time.sleep(0.5)
        stop_all(procs)
    from poem_ros.nodes.learner import find_bags
    bags = find_bags(out / 'bags')  # more than one if the recorder split the collection (recorder.split_*)
    if not bags:
        raise DemoError(f'collect: the recorder wrote no finished bag under {out / "bags"}; see {logs_of(procs)}')
    bag = bags[0]
    collect_s = time.monotonic() - t0

    ev_steps = int(cfg.evaluate.steps)
    deploy = _params(cfg, {'system': {'episode_steps': ev_steps},
                           'sim': {'mode': mode, 'episodes': 1, 'seed': seed, 'min_subscribers': 2,
                                   'start_timeout': timeout},
                           'recorder': {'out': str(out / 'deploy')},
                           'learner': {'bags': [str(b) for b in bags], 'out_dir': str(out / 'runs'), 'seed': seed},
                           'policy_server': {'policy_topic': '/learner/policy'}}, out / 'deploy.yaml')
    log(f"demo: learner fits {', '.join(map(str, bags))}; the policy server serves its actor; sim runs "
        f'{ev_steps} steps from {cfg.initial_state.value}')
    t1 = time.monotonic()
    watch = ProgressWatch(env)
    try:
        procs = [start_node(n, deploy, logs / 'deploy', env=env) for n in ('recorder', 'policy_server', 'learner')]
        sim = start_node('sim', deploy, logs / 'deploy', env=env)
        try:
            _wait(sim, procs, timeout, 'deploy', watch)
        finally:
            time.sleep(0.5)
            statuses = stop_all(procs)
    finally:
        watch.close()
    deploy_s = time.monotonic() - t1
    run = out / 'runs' / 'run_0000'
    returns = closed_loop_returns([out / 'deploy' / 'bag_0000'], cfg)
    offline = evaluate_run(run, cfg)
    system = make_system(cfg)
    key = system.score(cfg) if system.score_is_return else 'return'
    summary = json.loads((run / 'summary.json').read_text())
    result = {'closed_loop': {key: returns[0], 'episodes': len(returns)},
              'offline': offline,
              'agreement': abs(returns[0] - offline[key]) if key in offline else None,
              'mode': mode, 'data': data, 'collected_bag': str(bag), 'deployed_bag': str(out / 'deploy' / 'bag_0000'),
              'run': str(run), 'transitions': summary['transitions'], 'j_hat': summary['j_hat'],
              'seconds': {'collect': round(collect_s, 1), 'learn_and_deploy': round(deploy_s, 1)},
              'exit_status': statuses}
    (out / 'demo.json').write_text(json.dumps(result, indent=2, default=float))
    return result


def demo_config(path: Path | None, iterations: int | None) -> Setup:
    """The demo's config: the given file, else the shipped config/pendulum.yaml."""
    cfg = load_setup(path if path is not None else packaged_config('pendulum.yaml'))
    if iterations is not None:
        cfg = cfg.override({'optimizer': {'iterations': iterations}})
    return cfg

