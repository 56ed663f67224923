"""
The estimators behind `poem fit` (the config's ``method``), one registry for all of them.

A model estimator (poem, semi, nopg) builds a :class:`~poem_ros.learn.objective.Problem` and
ascends it with the one optimiser; an offline-RL estimator (d3rlpy's td3bc, iql, cql, bc) trains
d3rlpy's algorithm on the same transitions. Both fill the same ``RUN.partial`` directory
(``learn/run.py`` makes it and renames it) and return what summary.json says of the fit (a
:class:`~poem_ros.learn.summary.FitSummary`).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
import hashlib
import json
from pathlib import Path
import resource
import time
from typing import Any, TYPE_CHECKING

import numpy as np
from poem_ros.atomic import atomic_path, atomic_write_text
from poem_ros.baselines import offline_rl as orl
from poem_ros.core.dataset import Transitions
from poem_ros.core.optimise import optimise
from poem_ros.core.policies import export_actor, save_state
from poem_ros.envs.systems import make_system
from poem_ros.errors import DataError, UsageError
from poem_ros.learn import objective as obj
from poem_ros.learn.averager import build_averager_problem
from poem_ros.learn.events import EventLog
from poem_ros.learn.judge import Judge, judge_iterations
from poem_ros.learn.rollout import build_rollout_problem
from poem_ros.learn.settings import METHODS
from poem_ros.learn.summary import FitSummary
from poem_ros.schema import dump_tree

if TYPE_CHECKING:
    from poem_ros.learn.sections import ReadsProblemSections, ReadsRunSections

__all__ = [
    'Estimator',
    'ModelEstimator',
    'OfflineEstimator',
    'Hooks',
    'register',
    'estimator',
    'build_objective',
    'REGISTRY',
    'fit_identity',
    'j_hat_label',
]


@dataclass(frozen=True)
class Hooks:
    """
    How a fit talks to its caller.

    Log lines, one call per metrics row, and a stop request it polls.
    """

    log: Callable[[str], None] = obj.no_log
    on_iteration: Callable[[dict[str, Any]], None] | None = None
    should_stop: Callable[[], bool] | None = None
    judge: Judge | None = None
    """Scores every candidate actor by the true system too (poem fit --judge)."""

    def stopped(self) -> bool:
        """Whether the caller asked the fit to stop."""
        return self.should_stop is not None and self.should_stop()


class Estimator:
    """One value of ``method``: builds its objective (if it has one) and fills a run directory."""

    name: str
    summary: str
    pessimistic: bool = False
    """Whether its Ĵ is a pessimistic score rather than a value estimate."""

    def build(
        self, setup: ReadsProblemSections, data: Transitions, seed: int, log: obj.Log = obj.no_log
    ) -> obj.Problem:
        """Return the objective this estimator ascends."""
        raise UsageError(
            f'method {self.name!r} learns without a model objective (d3rlpy trains its own'
            ' critic); poem gradcheck, poem value and poem bench need poem, semi or nopg'
        )

    def fit(
        self, setup: ReadsRunSections, data: Transitions, partial: Path, seed: int, hooks: Hooks
    ) -> FitSummary:
        """Fill ``partial`` with the run's files; return what the fit says of itself."""
        raise NotImplementedError


REGISTRY: dict[str, Estimator] = {}


def register(est: Estimator) -> Estimator:
    """Add an estimator under its name."""
    REGISTRY[est.name] = est
    return est


def estimator(name: str) -> Estimator:
    """Return the registered estimator of a method."""
    if name not in REGISTRY:
        raise UsageError(f"method must be one of {', '.join(METHODS)}, got {name!r}")
    return REGISTRY[name]


def build_objective(setup: ReadsProblemSections, data: Transitions, seed: int,
                    log: obj.Log = obj.no_log) -> obj.Problem:
    """
    Return the objective of ``setup.method`` on these data, built by its registered estimator.

    What `poem fit` ascends, and what the checks (gradcheck, value, bench) judge.
    """
    return estimator(setup.method).build(setup, data, seed, log)


def fit_identity(setup: ReadsRunSections, data: Transitions, seed: int) -> str:
    """
    SHA-256 of what decides a fit.

    The resolved config (method included), the transitions and the seed.
    """
    digest = hashlib.sha256(dump_tree(setup.to_tree()).encode())
    for array in (
        data.states,
        data.actions,
        data.rewards,
        data.next_states,
        data.terminated,
        data.truncated,
        data.episodes,
    ):
        digest.update(np.ascontiguousarray(array).tobytes())
    digest.update(str(seed).encode())
    return digest.hexdigest()


def _streamer(metrics: Any, hooks: Hooks, events: EventLog) -> Callable[[dict[str, Any]], None]:
    """
    Return a callback that writes each metrics row, then passes it on.

    It appends the row to the open metrics.jsonl and the event files at once.
    """
    def record(row: dict[str, Any]) -> None:
        """Append the row to both logs, then pass it on."""
        metrics.write(json.dumps(row, default=float) + '\n')
        metrics.flush()
        events.row(row)
        if hooks.on_iteration is not None:
            hooks.on_iteration(row)
    return record


def _judging(stream: Callable[[dict[str, Any]], None], judge: Judge,
             problem: obj.Problem) -> Callable[[dict[str, Any]], None]:
    """
    Return ``stream`` that also keeps the builder's candidates and a few iterates for the judge.

    A row comes after its step: the actor then holds iterate ``iteration`` + 1.
    """
    judge.candidates.extend(problem.candidates)
    if not problem.candidates:
        judge.keep('iterate 0 (the start)', problem.actor)
    kept = judge_iterations(problem.settings.iterations)

    def record(row: dict[str, Any]) -> None:
        """Pass the row on; keep the iterate it leaves when it is one the judge scores."""
        stream(row)
        if row['iteration'] + 1 in kept - {0}:
            judge.keep(f"iterate {row['iteration'] + 1}", problem.actor)
    return record


def _peak_rss_mb() -> float:
    """Peak resident memory of this process (MiB)."""
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


@dataclass(frozen=True)
class ModelEstimator(Estimator):
    """
    An estimator with a model objective, ascended by :func:`~poem_ros.core.optimise.optimise`.

    metrics.jsonl is streamed while optimising and rewritten whole at the end, so a resumed fit
    ends with every iteration once.
    """

    name: str
    summary: str
    builder: Callable[..., obj.Problem]
    pessimistic: bool = False

    def build(
        self, setup: ReadsProblemSections, data: Transitions, seed: int, log: obj.Log = obj.no_log
    ) -> obj.Problem:
        """Return the estimator's Problem."""
        return self.builder(setup, data, seed, log)

    def fit(
        self, setup: ReadsRunSections, data: Transitions, partial: Path, seed: int, hooks: Hooks
    ) -> FitSummary:
        """Build, optimise, and write config, model, metrics and the actor into ``partial``."""
        partial.mkdir(parents=True, exist_ok=True)
        judge = hooks.judge
        problem = self.build(setup, data, seed, hooks.log)
        atomic_write_text(partial / 'config.yaml', dump_tree(setup.to_tree()))
        for name, arrays in problem.model_files.items():
            with atomic_path(partial / name, suffix='.npz') as tmp:
                np.savez(tmp, **arrays)
        t0 = time.perf_counter()
        events = EventLog(partial)
        for arrays in problem.model_files.values():
            if 'log_likelihood_history' in arrays:
                events.series('em/log_likelihood', arrays['log_likelihood_history'])
        with open(partial / 'metrics.jsonl', 'w') as metrics:
            stream = _streamer(metrics, hooks, events)
            if judge is not None:
                stream = _judging(stream, judge, problem)
            try:
                result = optimise(
                    problem.actor,
                    problem.objective,
                    problem.settings,
                    problem.holdout,
                    partial / 'checkpoint.pt',
                    stream,
                    hooks.should_stop,
                    fit_identity(setup, data, seed),
                )
            finally:
                events.close()
        if hooks.stopped():
            raise InterruptedError('fit stopped before it finished; the partial run can resume')
        opt_seconds = time.perf_counter() - t0
        atomic_write_text(partial / 'metrics.jsonl',
                          ''.join(json.dumps(row, default=float) + '\n' for row in result.history))
        problem.actor.load_state_dict(result.best_state)
        j_final = problem.objective.evaluate(problem.actor)[0]
        save_state(
            problem.actor,
            problem.spec,
            problem.state_map,
            problem.input_scale,
            partial / 'actor.state.pt',
        )
        export_actor(problem.actor, problem.spec['state_dim'], partial / 'actor.pt2')
        details = {
            **problem.model_summary,
            'rejected_steps': result.rejected_steps,
            'selection_score': result.best_score,
            'j_hat_last_iterate': result.final_j_hat,
            'objective': problem.data_used,
        }
        if problem.spec['kind'] == 'linear':
            details['gain'] = problem.actor.matrix().detach().reshape(-1).tolist()
        if judge is not None:
            judge.keep('the actor kept', problem.actor)
            details['judge'] = judge.report(problem.actor, problem.objective, hooks.log)
        return FitSummary(
            model_size=problem.model_size,
            model_size_unit=problem.model_size_unit,
            gamma=setup.gamma,
            mixture_seconds=problem.fit_seconds,
            optimise_seconds=opt_seconds,
            seconds_per_iteration=opt_seconds / max(1, len(result.history)),
            iterations=len(result.history),
            selected_iteration=result.best_iteration,
            selected_by='holdout' if problem.holdout is not None else 'last',
            j_hat=j_final,
            peak_rss_mb=_peak_rss_mb(),
            details=details,
        )


@dataclass(frozen=True)
class OfflineEstimator(Estimator):
    """
    Train a d3rlpy algorithm with its defaults for baselines.steps gradient steps.

    d3rlpy.d3 in place of the model; Ĵ does not exist. d3rlpy cannot resume, so an unfinished
    partial run is trained afresh, its files overwritten.
    """

    name: str
    summary: str

    def fit(
        self, setup: ReadsRunSections, data: Transitions, partial: Path, seed: int, hooks: Hooks
    ) -> FitSummary:
        """Train and write config, d3rlpy.d3, metrics and the greedy actor into ``partial``."""
        d3rlpy = orl.require_d3rlpy()
        if len(data) == 0:
            raise DataError('no transitions to learn from')
        system = make_system(setup)
        sm = system.state_map(setup.mixture.representation)
        base = setup.baselines
        low, high = orl.action_box(data, system.action_low, system.action_high)
        hooks.log(
            f'{self.name}: d3rlpy {d3rlpy.__version__} defaults, {base.steps} gradient steps on'
            f' {len(data)} transitions, actions scaled from {low.tolist()} … {high.tolist()} to'
            ' [-1, 1]'
        )
        partial.mkdir(parents=True, exist_ok=True)
        atomic_write_text(partial / 'config.yaml', dump_tree(setup.to_tree()))
        d3rlpy.seed(seed)
        dataset, rows = orl.d3rlpy_dataset(data, sm)
        algo = orl.make_algorithm(self.name, low, high)
        events = EventLog(partial)
        with open(partial / 'metrics.jsonl', 'w') as metrics:
            t0 = time.perf_counter()
            try:
                history = orl.train(
                    algo,
                    dataset,
                    base.steps,
                    base.steps_per_epoch,
                    _streamer(metrics, hooks, events),
                    hooks.should_stop,
                )
            finally:
                events.close()
            seconds = time.perf_counter() - t0
        if hooks.stopped():
            raise InterruptedError('fit stopped before it finished')
        orl.save_algorithm(algo, partial / 'd3rlpy.d3')
        actor = orl.greedy_actor(algo, sm, low, high)
        orl.save_greedy_state(actor, self.name, sm.model_dim, partial / 'actor.state.pt')
        export_actor(actor, data.state_dim, partial / 'actor.pt2')
        steps = history[-1]['iteration'] if history else 0
        return FitSummary(
            model_size=orl.parameter_count(algo),
            model_size_unit='parameters',
            gamma=algo.config.gamma,
            mixture_seconds=0.0,
            optimise_seconds=seconds,
            seconds_per_iteration=seconds / max(1, steps),
            iterations=steps,
            selected_iteration=steps,
            selected_by='last',
            j_hat=None,
            peak_rss_mb=_peak_rss_mb(),
            details={'d3rlpy_episodes': rows.episodes, 'd3rlpy': d3rlpy.__version__,
                     'algorithm_config': json.loads(algo.config.serialize())},
        )


register(ModelEstimator('poem', "POEM's mixture and the exact gradient of its closed-form Ĵ",
                        obj.build_mixture_problem))
register(
    ModelEstimator(
        'semi',
        "POEM's mixture critic, ascended by the semi-gradient of OffPAC/DPG",
        lambda setup, data, seed, log: obj.build_mixture_problem(
            setup, data, seed, log, semi=True
        ),
    )
)
register(
    ModelEstimator(
        'averager',
        'averager POEM: local linear dynamics, a state-centre value basis with the '
        'unknown state, value iteration then the exact gradient (docs/method.md §11)',
        build_averager_problem,
        pessimistic=True,
    )
)
register(
    ModelEstimator(
        'rollout',
        'policy search through rollouts of the local linear dynamics inside the data, from an '
        'LQR on the learned model (robots with many joints)',
        build_rollout_problem,
        pessimistic=True,
    )
)
register(ModelEstimator('nopg', "NOPG's n × n kernel model", obj.build_kernel_problem))
for _name, _help in (
    ('td3bc', "d3rlpy's TD3+BC"),
    ('iql', "d3rlpy's IQL"),
    ('cql', "d3rlpy's CQL (continuous)"),
    ('bc', "d3rlpy's behaviour cloning"),
):
    register(OfflineEstimator(_name, _help))


def j_hat_label(method: str) -> str:
    """
    How progress bars, logs and topics name a method's Ĵ.

    Averager POEM's is a pessimistic score, not a value.
    """
    return 'Ĵ (pessimistic score)' if estimator(method).pessimistic else 'Ĵ'
