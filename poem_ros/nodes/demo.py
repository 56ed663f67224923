"""
`poem demo`: the whole product as separate node processes, judged on what the robot did.

1. collect: sim + behaviour + recorder → ``OUT/bags/bag_0000``: ``--data grid`` (default) cycles
   the sim through the thesis's 50 × 50 lattice of start states for one step each while the
   behaviour sweeps the torques {-2, 0, 2}; ``--data random`` runs ``--episodes`` episodes of
   ``--steps`` random torques from uniform starts over the whole state box;
2. learn and deploy: learner (fits the bag, announces the actor) + policy server (loads it) +
   recorder + sim from hanging down for ``evaluate.steps`` steps → ``OUT/deploy/bag_0000``;
3. judge: the closed-loop return computed from the deployed run's recorded joint_states, beside
   the offline ``poem evaluate`` of the same actor.pt2.
The sim runs in lock step by default (each step waits for the answer: deterministic, faster than
real time); ``--realtime`` runs it on its 1/dt timer instead. A phase ends on evidence, not on a
timer: the sim keeps pace with the recorder (``sim.pace_by``) and reports what it published; the
phase ends once the recorder has written all of it, every node has stopped with status 0 and the
closed bags hold every message; a recorder that writes nothing new for ``stall`` seconds fails the
phase by name. The start of a phase is waited for while it moves: until the sim's first episode,
every node not yet up (the recorder until its ``~/status`` is heard, any other until it is on the
ROS graph) is watched by its CPU time, and only one whose CPU time stands still for
``start_stall`` seconds fails the phase, by name; a slow start on a starved core that is still
importing is waited for. Once every node is up, the sim must start within ``start_stall``.
"""

from __future__ import annotations

from collections.abc import Callable
import json
from pathlib import Path
import time
from typing import Any

import numpy as np
from poem_ros.bags import bag_info, read_transitions
from poem_ros.bags.files import find_bags
from poem_ros.envs.systems import make_system
from poem_ros.errors import DemoError
from poem_ros.nodes.processes import cpu_seconds, NodeProcess, ros_env, start_node, stop_all
from poem_ros.nodes.watch import Watch
from poem_ros.report.evaluation import evaluate_run
from poem_ros.schema import dump_parameters
from poem_ros.settings import load_setup, packaged_config, Setup

__all__ = ['START_STALL', 'run_demo', 'closed_loop_returns', 'collect_settings', 'demo_config']

START_STALL = 120.0
"""Seconds a starting node may use no CPU time at all (or the sim, with every node up, wait for its
first episode) before the phase fails naming it."""


def _params(cfg: Setup, over: dict[str, Any], path: Path) -> Path:
    """Write the config with overrides as a ROS parameter file."""
    path.write_text(dump_parameters(cfg.override(over)))
    return path


def _check_others(watch: Watch, others: list[NodeProcess], what: str) -> None:
    """
    Raise if the learner reported a failed fit or one of ``others`` has exited.

    Naming its log.
    """
    if watch.failure is not None:
        raise DemoError(
            f'{what}: the learner reported on ~/progress: {watch.failure} (log: {logs_of(others)})'
        )
    dead = [p for p in others if not p.running()]
    if dead:
        raise DemoError(
            f'{what}: {dead[0].name} exited early (status {dead[0].popen.returncode}); '
            f'see {dead[0].log}:\n{dead[0].tail()}'
        )


def _wait(
    proc: NodeProcess, others: list[NodeProcess], timeout: float, what: str, watch: Watch
) -> None:
    """
    Wait for ``proc`` to exit 0 while the others keep running.

    Also while the learner reports no failed fit; raise naming the culprit's log.
    """
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        rc = proc.wait(0.2)
        if rc is not None:
            if rc != 0:
                raise DemoError(
                    f'{what}: {proc.name} exited with status {rc}; see {proc.log}:\n{proc.tail()}'
                )
            return
        _check_others(watch, others, what)
    raise DemoError(
        f'{what}: {proc.name} did not finish within {timeout:.0f} s; see'
        f' {proc.log}:\n{proc.tail()}'
    )


def _used(cpu: tuple[float, str] | None, age: float) -> str:
    """Return a starting node's CPU time and state, in words."""
    if cpu is None:
        return f'its CPU time unknown after {age:.0f} s'
    return f'{cpu[0]:.2f} s of CPU in {age:.0f} s, now {cpu[1]}'


def _await_start(
    sim: NodeProcess, procs: list[NodeProcess], recorder: NodeProcess, watch: Watch, what: str,
    limit: float,
) -> None:
    """
    Wait for the sim's first episode while the start moves.

    A node not yet up (the recorder until its ~/status is heard, any other until it is on the
    graph) whose CPU time has not moved for ``limit`` seconds fails the phase, named, with its
    state; so does a sim that has not begun ``limit`` seconds after every node was up. The others
    must keep running and no fit fail; a sim that exits is left to :func:`_wait`.
    """
    nodes = [*procs, sim]
    seen = {p.name: cpu_seconds(p.popen.pid) for p in nodes}
    moved = {p.name: p.started for p in nodes}
    ready: set[str] = set()
    all_up: float | None = None
    while sim.running() and not watch.started():
        _check_others(watch, procs, what)
        now, up = time.monotonic(), watch.up()
        ready |= {p.name for p in nodes
                  if (Watch.RECORDER in watch.latest if p is recorder else p.name in up)}
        pending = [p for p in nodes if p.name not in ready]
        for proc in pending:
            cpu = cpu_seconds(proc.popen.pid)
            if cpu is not None and (seen[proc.name] is None or cpu[0] != seen[proc.name][0]):
                moved[proc.name] = now
            seen[proc.name] = cpu
        stalled = next((p for p in pending if now - moved[p.name] > limit), None)
        if stalled is not None:
            raise DemoError(
                f'{what}: {stalled.name} stalled while starting: no CPU time for {limit:.0f} s and'
                f' not up yet ({_used(seen[stalled.name], now - stalled.started)}); see'
                f' {stalled.log}:\n{stalled.tail()}'
            )
        all_up = None if pending else (all_up or now)
        if all_up is not None and now - all_up > limit:
            raise DemoError(
                f'{what}: every node is up, but the sim has not begun its first episode'
                f' {limit:.0f} s later (it waits for the subscribers, the commander and the'
                f" recorder's match it needs); see {sim.log}:\n{sim.tail()}"
            )
        time.sleep(0.2)


def _await_server(watch: Watch, procs: list[NodeProcess], what: str, timeout: float) -> None:
    """
    Wait until the policy server serves an actor to the recorder.

    Its command publisher must have matched the recorder from the writer's side: a reader can match
    a writer before the writer matches it, and the commands sent in between never reach it. The
    others must keep running and no fit fail.
    """
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        _, values = watch.latest.get(Watch.SERVER, ('', {}))
        if values.get('actor') and int(values.get('listeners', '0')) >= 1:
            return
        _check_others(watch, procs, what)
        time.sleep(0.05)
    raise DemoError(
        f'{what}: the policy server served no actor to the recorder within {timeout:.0f} s (log: '
        f'{logs_of(procs)})'
    )


def _await_recorded(
    watch: Watch, want: dict[str, int], recorder: NodeProcess, what: str, stall: float
) -> None:
    """
    Wait until the recorder's status shows every message the sim published.

    Fail once it has written nothing new for ``stall`` seconds or has exited.
    """
    last: dict[str, int] = {}
    since = time.monotonic()
    while True:
        got = watch.counts(Watch.RECORDER)
        missing = {t: f'{got.get(t, 0)} of {n}' for t, n in want.items() if got.get(t, 0) < n}
        if not missing:
            return
        if got != last:
            last, since = got, time.monotonic()
        gone = not recorder.running()
        if gone or time.monotonic() - since > stall:
            why = (
                f'exited (status {recorder.popen.returncode})'
                if gone
                else f'wrote nothing new for {stall:.0f} s'
            )
            raise DemoError(
                f'{what}: the recorder {why} before it held what the sim published '
                f'({", ".join(f"{t} {m}" for t, m in missing.items())}); see {recorder.log}:\n'
                f'{recorder.tail()}'
            )
        time.sleep(0.1)


def _stop(procs: list[NodeProcess], what: str) -> dict[str, int]:
    """
    Stop the phase's nodes and fail on the first non-zero exit status.

    Each is waited for while it writes.
    """
    statuses = stop_all(procs)
    for proc in procs:
        if statuses[proc.name] != 0:
            raise DemoError(
                f'{what}: {proc.name} exited with status {statuses[proc.name]} when stopped; see '
                f'{proc.log}:\n{proc.tail()}'
            )
    return statuses


def _check_bags(
    bags: list[Path], want: dict[str, int], cfg: Setup, what: str, where: Path
) -> None:
    """
    Check that the finished bags hold every message the sim published.

    Topic by topic, and every command it heard.
    """
    if not bags:
        raise DemoError(f'{what}: the recorder wrote no finished bag under {where}')
    held: dict[str, int] = {}
    for bag in bags:
        for topic, row in bag_info(bag, cfg)['topics'].items():
            held[topic] = held.get(topic, 0) + int(row['count'])
    short = {t: f'{held.get(t, 0)} of {n}' for t, n in want.items() if held.get(t, 0) < n}
    if short:
        raise DemoError(f'{what}: the bags under {where} lack messages the sim published '
                        f'({", ".join(f"{t} {m}" for t, m in short.items())})')


def _phase(
    what: str,
    sim: NodeProcess,
    procs: list[NodeProcess],
    recorder: NodeProcess,
    watch: Watch,
    timeout: float,
    stall: float,
    start_stall: float = START_STALL,
) -> tuple[dict[str, int], dict[str, int]]:
    """
    Run a phase to its evidence.

    The start is waited for while it moves (:func:`_await_start`, ``start_stall``); the sim exits 0
    with its counts on ``~/status``, the recorder has written them, every other node stops with
    status 0. Returns the sim's counts and the exit statuses; after a failure every node is still
    stopped (and its files kept).
    """
    try:
        _await_start(sim, procs, recorder, watch, what, start_stall)
        _wait(sim, procs, timeout, what, watch)
        published = watch.counts(Watch.SIM)
        if not published:
            raise DemoError(
                f'{what}: the sim exited without its counts on {Watch.SIM}; see'
                f' {sim.log}:\n{sim.tail()}'
            )
        _await_recorded(watch, published, recorder, what, stall)
        return published, _stop(procs, what)
    finally:
        stop_all([p for p in procs + [sim] if p.running()])


def _counted(counts: dict[str, int]) -> str:
    """Per-topic counts in a line."""
    return ', '.join(f'{t.rsplit("/", 1)[-1]} {n}' for t, n in counts.items())


def logs_of(procs: list[NodeProcess]) -> str:
    """Return the directory holding these processes' logs."""
    return str(procs[0].log.parent) if procs else ''


def closed_loop_returns(bags: list[Path], cfg: Setup) -> list[float]:
    """
    Undiscounted return of each recorded episode.

    With rewards recomputed from the recorded joint_states (state and applied effort) by the
    configured reward function.
    """
    data = read_transitions(bags, cfg)
    rewards = make_system(cfg).bag_reward(cfg.topics.reward_function)(data.states, data.actions)
    return [float(rewards[data.episodes == e].sum()) for e in np.unique(data.episodes)]


def collect_settings(
    cfg: Setup, data: str, episodes: int, steps: int, seed: int
) -> dict[str, Any]:
    """
    Config overrides of the collection phase.

    'grid' cycles the sim through the data.grid lattice of start states, one step each, while the
    behaviour sweeps the action levels (the thesis's grid, logged over topics); 'random' runs
    random actions from uniform starts over the system's collection box (the pendulum's: every
    angle, ±max_speed; a MuJoCo task's start box); 'behavior' runs behavior.kind from there (a
    system without a grid logs random data for 'grid').
    """
    system = make_system(cfg)
    if data == 'grid' and system.grid_data:
        grid = [int(g) for g in cfg.data.grid]
        states = system.grid(tuple(grid)).states
        return {'system': {'episode_steps': 1}, 'behavior': {'kind': 'sweep', 'levels': grid[2]},
                'initial_state': {'kind': 'fixed', 'value': states.reshape(-1).tolist()},
                'sim': {'episodes': len(states)}}
    low, high = system.collect_box()
    kind = cfg.behavior.kind if data == 'behavior' else 'random'
    return {'system': {'episode_steps': steps}, 'behavior': {'kind': kind, 'seed': seed},
            'initial_state': {'kind': 'uniform', 'low': low.tolist(), 'high': high.tolist()},
            'sim': {'episodes': episodes}}


def run_demo(
    cfg: Setup,
    out: Path,
    data: str,
    episodes: int,
    steps: int,
    seed: int,
    realtime: bool = False,
    timeout: float = 1800.0,
    log: Callable[[str], None] = print,
    start: Callable[..., NodeProcess] = start_node,
    stall: float = 60.0,
    rounds: int = 0,
    explore_episodes: int = 20,
    explore_std: float = 0.5,
    start_stall: float = START_STALL,
) -> dict[str, Any]:
    """
    Run the three phases in ``out`` and return the closed-loop and offline figures.

    ``start`` starts a node process (:func:`start_node`); ``stall`` is how long a recorder may
    write nothing new before the phase fails, ``start_stall`` how long a starting node may use no
    CPU time (the sim's own start deadline is only the phase's ``timeout``, a backstop). With
    ``rounds``, iterated learning follows: each round the current actor explores
    (``explore_episodes`` episodes with N(0, ``explore_std``²) on its actions, recorded), the
    learner refits every bag so far and the new actor is deployed and judged as in phase 2.
    """
    out.mkdir(parents=True, exist_ok=True)
    env = ros_env()
    mode = 'realtime' if realtime else 'lockstep'
    pace = {'mode': mode, 'seed': seed, 'min_subscribers': 2, 'status_subscribers': 1,
            'wait_for_commander': True,
            'pace_by': Watch.RECORDER, 'pace_timeout': stall}
    over = collect_settings(cfg, data, episodes, steps, seed)
    collect = _params(cfg, {**over, 'sim': {**over['sim'], **pace, 'start_timeout': timeout},
                            'recorder': {'out': str(out / 'bags')}}, out / 'collect.yaml')
    log(
        f"demo: collecting {over['sim']['episodes']} episode(s) of"
        f" {over['system']['episode_steps']} step(s) ({over['behavior']['kind']} behaviour,"
        f" {mode}) into {out / 'bags'}"
    )
    t0 = time.monotonic()
    watch = Watch(env)
    phases = _Phases(cfg, out, env, start, watch, pace, timeout, stall, start_stall)
    try:
        bags, collected = phases.record('collect', collect, out / 'bags', ('behaviour',))
        collect_s = time.monotonic() - t0
        log(
            f'demo: the bag holds every message the sim published ({_counted(collected)}) in'
            f' {collect_s:.1f} s'
        )
        history = [phases.learn_and_deploy(bags, seed, 'deploy', log)]
        _log_round(log, 'demo:', history[0])
        for r in range(1, rounds + 1):
            t_r = time.monotonic()
            explore = _explore_params(cfg, out, r, steps, pace, explore_episodes, explore_std,
                                      seed, timeout, history[-1]['run'])
            log(
                f"round {r}: {history[-1]['run']} explores {explore_episodes} episode(s) of"
                f' {steps} steps from {cfg.initial_state.kind} starts with N(0, {explore_std}²) on'
                ' its actions'
            )
            new, _ = phases.record(
                f'round {r} explore', explore, out / 'explore' / f'round_{r}', ('policy_server',)
            )
            bags = bags + new
            row = phases.learn_and_deploy(bags, seed, f'deploy_{r}', log)
            row.update(round=r, seconds_round=round(time.monotonic() - t_r, 1))
            _log_round(log, f'round {r}:', row)
            history.append(row)
    finally:
        watch.close()
    result = _result(history, mode, data, find_bags(out / 'bags'), collected, collect_s, rounds)
    (out / 'demo.json').write_text(json.dumps(result, indent=2, default=float))
    return result


def _log_round(log: Callable[[str], None], prefix: str, row: dict[str, Any]) -> None:
    """Log a deploy's transitions and its closed-loop figure beside the offline one."""
    log(
        f"{prefix} {row['transitions']} transitions; closed-loop {row['key']}"
        f" {row['closed_loop']:.1f} (offline"
        f" {row['offline'].get(row['key'], float('nan')):.1f})"
    )


SIM_SERVER = {'max_unsupported_s': 0.0}
"""The demo's policy server is never cut off for leaving the data: in a sim its closed loop is
compared with the offline evaluation of the same actor, which nothing cuts off, and exploration
leaves the data on purpose (on a robot, policy_server.max_unsupported_s stays on)."""


def _explore_params(cfg: Setup, out: Path, r: int, steps: int, pace: dict[str, Any],
                    episodes: int, std: float, seed: int, timeout: float, actor: str) -> Path:
    """Write the parameter file of round ``r``'s exploration: ``actor`` with N(0, std²) noise."""
    return _params(
        cfg,
        {
            'system': {'episode_steps': steps},
            'sim': {**pace, 'episodes': episodes, 'seed': seed + r, 'start_timeout': timeout},
            'recorder': {'out': str(out / 'explore' / f'round_{r}')},
            'policy_server': {'actor': actor, 'explore_std': std, 'seed': seed + r, **SIM_SERVER},
        },
        out / f'explore_{r}.yaml',
    )


ROUND_KEYS = ('run', 'transitions', 'closed_loop', 'offline', 'j_hat', 'deployed_bag', 'seconds')
"""What demo.json keeps of each round."""


def _result(history: list[dict[str, Any]], mode: str, data: str, collected_bags: list[Path],
            collected: dict[str, int], collect_s: float, rounds: int) -> dict[str, Any]:
    """Return demo.json: the first deploy's closed-loop and offline figures, and every round's."""
    first = history[0]
    key = first['key']
    result = {
        'closed_loop': {
            key: first['closed_loop'],
            'episodes': first['episodes'],
            'returns': first['returns'],
        },
        'offline': first['offline'],
        'agreement': (
            abs(first['closed_loop'] - first['offline'][key]) if key in first['offline'] else None
        ),
        'mode': mode,
        'data': data,
        'collected_bags': [str(b) for b in collected_bags],
        'collected_messages': collected,
        'deployed_bag': first['deployed_bag'],
        'run': first['run'],
        'transitions': first['transitions'],
        'j_hat': first['j_hat'],
        'seconds': {'collect': round(collect_s, 1), 'learn_and_deploy': first['seconds']},
        'exit_status': first['exit_status'],
    }
    if rounds:
        result['rounds'] = [{k: row[k] for k in ROUND_KEYS} | {'round': i}
                            for i, row in enumerate(history)]
    return result


class _Phases:
    """
    The demo's phases as node processes on one domain.

    A recording phase, and learn-and-deploy.
    """

    def __init__(
        self,
        cfg: Setup,
        out: Path,
        env: dict[str, str],
        start: Callable[..., NodeProcess],
        watch: Watch,
        pace: dict[str, Any],
        timeout: float,
        stall: float,
        start_stall: float = START_STALL,
    ) -> None:
        """Bind what every phase shares."""
        self.cfg, self.out, self.env, self.start, self.watch = cfg, out, env, start, watch
        self.pace, self.timeout, self.stall, self.start_stall = pace, timeout, stall, start_stall
        self.deployed = 0

    def record(
        self, what: str, params: Path, where: Path, drivers: tuple[str, ...]
    ) -> tuple[list[Path], dict[str, int]]:
        """
        Sim + ``drivers`` + recorder into ``where`` until the bags hold everything.

        bags, the sim's counts.
        """
        logs = self.out / 'logs' / what.replace(' ', '_')
        self.watch.forget()
        recorder = self.start('recorder', params, logs, env=self.env, writes=(where,))
        procs = [recorder] + [self.start(n, params, logs, env=self.env) for n in drivers]
        if 'policy_server' in drivers:
            self._await_server(procs, what)
        sim = self.start('sim', params, logs, env=self.env)
        published, _ = _phase(
            what, sim, procs, recorder, self.watch, self.timeout, self.stall, self.start_stall
        )
        bags = find_bags(
            where
        )  # more than one if the recorder split the collection (recorder.split_*)
        _check_bags(bags, published, self.cfg, what, where)
        return bags, published

    def _await_server(self, procs: list[NodeProcess], what: str) -> None:
        """
        Make the policy server serve an actor to the recorder before the sim starts.

        Every node is stopped on failure.
        """
        try:
            _await_server(self.watch, procs, what, self.timeout)
        except DemoError:
            stop_all([p for p in procs if p.running()])
            raise

    def learn_and_deploy(
        self, bags: list[Path], seed: int, name: str, log: Callable[[str], None]
    ) -> dict[str, Any]:
        """
        Deploy into OUT/``name``: the run, its closed-loop and offline figures.

        Learner (fits ``bags``, announces) + policy server + recorder + sim for evaluate.steps from
        µ0.
        """
        cfg, out = self.cfg, self.out
        starts, ev_steps = make_system(cfg).judged_episodes()
        deploy = _params(
            cfg,
            {
                'system': {'episode_steps': ev_steps},
                'initial_state': {'kind': 'fixed', 'value': starts.reshape(-1).tolist()},
                'sim': {**self.pace, 'episodes': len(starts), 'start_timeout': self.timeout},
                'recorder': {'out': str(out / name)},
                'learner': {
                    'bags': [str(b) for b in bags],
                    'out_dir': str(out / 'runs'),
                    'seed': seed,
                },
                'policy_server': {'policy_topic': '/learner/policy', **SIM_SERVER},
            },
            out / f'{name}.yaml',
        )
        log(
            f'demo: learner fits {len(bags)} bag(s)'
            f" ({', '.join(map(str, bags[:3]))}{' …' if len(bags) > 3 else ''}); the policy server"
            f' serves its actor; sim runs {len(starts)} episode(s) of at most {ev_steps} steps'
            ' from the evaluation starts'
        )
        t1 = time.monotonic()
        logs = out / 'logs' / name
        self.watch.forget()
        recorder = self.start('recorder', deploy, logs, env=self.env, writes=(out / name,))
        procs = (
            [recorder]
            + [self.start(n, deploy, logs, env=self.env) for n in ('policy_server', 'learner')]
        )
        self._await_server(procs, name)
        sim = self.start('sim', deploy, logs, env=self.env)
        deployed, statuses = _phase(
            name, sim, procs, recorder, self.watch, self.timeout, self.stall, self.start_stall
        )
        deployed_bags = find_bags(out / name)
        _check_bags(deployed_bags, deployed, cfg, name, out / name)
        run = out / 'runs' / f'run_{self.deployed:04d}'
        self.deployed += 1
        returns = closed_loop_returns(deployed_bags, cfg)
        system = make_system(cfg)
        key = system.score() if system.score_is_return else 'return'
        summary = json.loads((run / 'summary.json').read_text())
        return {
            'key': key,
            'closed_loop': float(np.mean(returns)),
            'returns': returns,
            'episodes': len(returns),
            'offline': evaluate_run(run, cfg),
            'run': str(run),
            'transitions': summary['transitions'],
            'j_hat': summary['j_hat'],
            'deployed_bag': str(deployed_bags[0]),
            'seconds': round(time.monotonic() - t1, 1),
            'exit_status': statuses,
        }


def demo_config(path: Path | None, iterations: int | None) -> Setup:
    """Return the demo's config: the given file, else the shipped config/pendulum.yaml."""
    cfg = load_setup(path if path is not None else packaged_config('pendulum.yaml'))
    if iterations is not None:
        cfg = cfg.override({'optimizer': {'iterations': iterations}})
    return cfg
