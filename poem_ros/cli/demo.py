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
import time
from pathlib import Path
from typing import Any

import numpy as np

from poem_ros.bags import read_transitions, reward_function
from poem_ros.config import dump_parameters, merge, packaged_config
from poem_ros.nodes.processes import NodeProcess, ros_env, start_node, stop_all

__all__ = ['DemoError', 'run_demo', 'closed_loop_returns']


_FIT_FAILED = 'fit failed:'  # what the learner node logs when a fit raises


class DemoError(RuntimeError):
    """A demo phase that did not finish (a node exited or timed out); the message names its log."""


def _params(cfg: dict[str, Any], over: dict[str, Any], path: Path) -> Path:
    """Write the config with overrides as a ROS parameter file."""
    path.write_text(dump_parameters(merge(cfg, over)))
    return path


def _wait(proc: NodeProcess, others: list[NodeProcess], timeout: float, what: str) -> None:
    """Wait for ``proc`` to exit 0 while the others keep running; raise naming the culprit's log."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        rc = proc.wait(0.2)
        if rc is not None:
            if rc != 0:
                raise DemoError(f'{what}: {proc.name} exited with status {rc}; see {proc.log}:\n{proc.tail()}')
            return
        failed = [line for p in others for line in p.tail(5).splitlines() if _FIT_FAILED in line]
        if failed:
            reason = failed[0].split(_FIT_FAILED, 1)[1].strip()
            raise DemoError(f'{what}: the learner could not fit the bag: {reason} (log: {logs_of(others)})')
        dead = [p for p in others if not p.running()]
        if dead:
            raise DemoError(f'{what}: {dead[0].name} exited early (status {dead[0].popen.returncode}); '
                            f'see {dead[0].log}:\n{dead[0].tail()}')
    raise DemoError(f'{what}: {proc.name} did not finish within {timeout:.0f} s; see {proc.log}:\n{proc.tail()}')


def logs_of(procs: list[NodeProcess]) -> str:
    """The directory holding these processes' logs."""
    return str(procs[0].log.parent) if procs else ''


def closed_loop_returns(bags: list[Path], cfg: dict[str, Any]) -> list[float]:
    """Undiscounted return of each recorded episode, with rewards recomputed from the recorded
    joint_states (state and applied effort) by the configured reward function."""
    data = read_transitions(bags, cfg)
    rewards = reward_function(cfg)(data.states, data.actions)
    return [float(rewards[data.episodes == e].sum()) for e in np.unique(data.episodes)]


def collect_settings(cfg: dict[str, Any], data: str, episodes: int, steps: int, seed: int) -> dict[str, Any]:
    """Config overrides of the collection phase: 'grid' cycles the sim through the data.grid
    lattice of start states, one step each, while the behaviour sweeps the action levels (the
    thesis's grid, logged over topics); 'random' runs random actions from uniform starts over the
    whole state box."""
    from poem_ros.envs.generators import pendulum_grid
    from poem_ros.envs.pendulum import PendulumParams
    if cfg['system']['name'] != 'pendulum':
        low, high = list(cfg['data']['initial_low']), list(cfg['data']['initial_high'])
        return {'system': {'episode_steps': steps}, 'behavior': {'kind': 'random', 'seed': seed},
                'initial_state': {'kind': 'uniform', 'low': low, 'high': high}, 'sim': {'episodes': episodes}}
    if data == 'grid':
        grid = [int(g) for g in cfg['data']['grid']]
        states = pendulum_grid(PendulumParams.from_config(cfg), grid).states
        return {'system': {'episode_steps': 1}, 'behavior': {'kind': 'sweep', 'levels': grid[2]},
                'initial_state': {'kind': 'fixed', 'value': states.reshape(-1).tolist()},
                'sim': {'episodes': len(states)}}
    speed = float(cfg['system']['max_speed'])
    return {'system': {'episode_steps': steps}, 'behavior': {'kind': 'random', 'seed': seed},
            'initial_state': {'kind': 'uniform', 'low': [-np.pi, -speed], 'high': [np.pi, speed]},
            'sim': {'episodes': episodes}}


def run_demo(cfg: dict[str, Any], out: Path, data: str, episodes: int, steps: int, seed: int,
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
    bag = out / 'bags' / 'bag_0000'
    collect_s = time.monotonic() - t0

    ev_steps = int(cfg['evaluate']['steps'])
    deploy = _params(cfg, {'system': {'episode_steps': ev_steps},
                           'sim': {'mode': mode, 'episodes': 1, 'seed': seed, 'min_subscribers': 2,
                                   'start_timeout': timeout},
                           'recorder': {'out': str(out / 'deploy')},
                           'learner': {'bags': [str(bag)], 'out_dir': str(out / 'runs'), 'seed': seed},
                           'policy_server': {'policy_topic': '/learner/policy'}}, out / 'deploy.yaml')
    log(f'demo: learner fits {bag}; the policy server serves its actor; sim runs {ev_steps} steps from '
        f'{cfg["initial_state"]["value"]}')
    t1 = time.monotonic()
    procs = [start_node(n, deploy, logs / 'deploy', env=env) for n in ('recorder', 'policy_server', 'learner')]
    sim = start_node('sim', deploy, logs / 'deploy', env=env)
    try:
        _wait(sim, procs, timeout, 'deploy')
    finally:
        time.sleep(0.5)
        statuses = stop_all(procs)
    deploy_s = time.monotonic() - t1
    run = out / 'runs' / 'run_0000'
    returns = closed_loop_returns([out / 'deploy' / 'bag_0000'], cfg)
    offline = evaluate_run(run, cfg)
    key = f'hanging_down_{ev_steps}' if cfg['system']['name'] == 'pendulum' else 'return'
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


def demo_config(path: Path | None, iterations: int | None) -> dict[str, Any]:
    """The demo's config: the given file, else the shipped config/pendulum.yaml."""
    from poem_ros.config import load_config
    cfg = load_config(path if path is not None else packaged_config('pendulum.yaml'))
    if iterations is not None:
        cfg = merge(cfg, {'optimizer': {'iterations': iterations}})
    return cfg

