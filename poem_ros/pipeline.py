"""Bags → transitions → mixture → optimisation → run directory: what `poem fit` and the learner call.

The run directory is built under ``RUN.partial`` (where a checkpoint lets an interrupted fit
resume) and renamed to ``RUN`` only when every file is written, so nothing half-finished ever
looks like a run. The true system is never consulted here.
"""

from __future__ import annotations

import json
import math
import os
import resource
import shutil
import time
from collections.abc import Callable
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from poem_ros.config import OFFLINE_RL, dump_config, system_dims
from poem_ros.core.dataset import DataError, Transitions
from poem_ros.core.guards import DensityPenalty, density_floor
from poem_ros.core.mixture import EMSettings
from poem_ros.core.model import ModelSettings, PoemModel, fit_model
from poem_ros.core.optimise import OptimisationResult, OptimiserSettings, optimise
from poem_ros.core.nopg import KernelModel, KernelObjective, KernelSettings, fit_kernel_model
from poem_ros.core.poem import EnsembleObjective, Objective, SemiGradientObjective
from poem_ros.core.policies import build_actor, export_actor, save_state
from poem_ros.core.representation import StateMap, Standardizer
from poem_ros.core.transition import make_integral

__all__ = ['Problem', 'prepare', 'fit_run', 'RunError', 'state_map_for', 'action_limits', 'initial_states',
           'make_actor', 'model_settings', 'kernel_settings', 'objective_for', 'actor_spec', 'planned_steps',
           'progress_figures', 'bootstrap_episodes', 'fit_ensemble']


class RunError(RuntimeError):
    """A run directory cannot be written (exists already, bad target)."""


def state_map_for(cfg: dict[str, Any]) -> StateMap:
    """(cos θ, sin θ, θ̇) for the pendulum unless mixture.representation is 'raw'."""
    ds, _ = system_dims(cfg)
    rep = cfg['mixture']['representation']
    if rep not in ('auto', 'raw', 'angle'):
        raise ValueError(f"mixture.representation must be auto, raw or angle, got {rep!r}")
    if cfg['system']['name'] == 'pendulum' and rep in ('auto', 'angle'):
        return StateMap(ds, (0,))
    return StateMap(ds, ())


def action_limits(cfg: dict[str, Any]) -> tuple[np.ndarray, np.ndarray]:
    """Actuator bounds (±inf for the LQR)."""
    _, da = system_dims(cfg)
    if cfg['system']['name'] == 'pendulum':
        t = cfg['system']['max_torque']
        return np.full(da, -t), np.full(da, t)
    return np.full(da, -np.inf), np.full(da, np.inf)


def initial_states(cfg: dict[str, Any], data: Transitions | None, seed: int, count: int = 256) -> np.ndarray:
    """The states µ0 averages over: fixed points, a seeded sample of the box, or data episode starts."""
    ds, _ = system_dims(cfg)
    init = cfg['initial_state']
    if init['kind'] == 'fixed':
        return np.asarray(init['value'], dtype=np.float64).reshape(-1, ds)
    if init['kind'] == 'uniform':
        rng = np.random.default_rng(seed)
        return rng.uniform(init['low'], init['high'], size=(count, ds))
    if data is None:
        raise ValueError("initial_state.kind 'data' needs transitions")
    starts = data.states[data.episode_starts]
    if len(starts) > count:
        starts = starts[np.random.default_rng(seed).choice(len(starts), count, replace=False)]
    return starts


def model_settings(cfg: dict[str, Any]) -> ModelSettings:
    """The mixture part of the config as settings."""
    m = cfg['mixture']
    return ModelSettings(components=tuple(m['components']), select_k=m['select_k'], covariance=m['covariance'],
                         em=EMSettings(ridge=m['ridge'], tol=m['tol'], max_iter=m['max_iter'],
                                       kmeans_init=m['kmeans_init']),
                         dequantize=m['dequantize'], action_floor=m['action_floor'],
                         q_kind=cfg['qvalue']['kind'], q_iterations=cfg['qvalue']['iterations'],
                         reward_experts=m['reward_experts'])


def kernel_settings(cfg: dict[str, Any]) -> KernelSettings:
    """The nopg part of the config as settings."""
    k = cfg['nopg']
    return KernelSettings(state_factor=k['state_bandwidth_factor'], action_factor=k['action_bandwidth_factor'],
                          cv_bandwidths=k['cv_bandwidths'], cv_folds=k['cv_folds'],
                          cv_max_samples=k['cv_max_samples'], sparse_k=k['sparse_k'], chunk=k['chunk'])


def actor_spec(cfg: dict[str, Any]) -> dict[str, Any]:
    """The JSON hyper-parameters of the configured actor."""
    ds, da = system_dims(cfg)
    low, high = action_limits(cfg)
    pol = cfg['policy']
    limit = high.tolist() if np.all(np.isfinite(high)) else None
    init = pol['init_gain'] or (cfg['behavior']['gain'] if len(cfg['behavior']['gain']) == ds * da else [0.0] * ds * da)
    return {'kind': pol['kind'], 'state_dim': ds, 'action_dim': da, 'hidden': list(pol['hidden']),
            'activation': pol['activation'], 'limit': limit, 'structure': pol['gain_structure'],
            'init_gain': list(init)}


def make_actor(cfg: dict[str, Any], state_map: StateMap, data: Transitions, seed: int) -> tuple[nn.Module, dict[str, Any], Standardizer]:
    """A freshly initialised actor whose input scaling comes from the data."""
    torch.manual_seed(seed)
    scale = Standardizer.fit(state_map.forward(torch.as_tensor(data.states)))
    spec = actor_spec(cfg)
    return build_actor(spec, state_map, scale), spec, scale


def objective_for(cfg: dict[str, Any], model: PoemModel, s0: np.ndarray, support: np.ndarray, seed: int) -> Objective:
    """One model's Ĵ with the configured transition integral."""
    tr = cfg['transition']
    integral = make_integral(tr['integral'], model, tr['samples'], seed, torch.as_tensor(support))
    return Objective(model, integral, torch.as_tensor(s0), cfg['gamma'])


def _split(data: Transitions, fraction: float, seed: int) -> tuple[Transitions, Transitions | None]:
    """Train/held-out split by whole episodes."""
    if fraction <= 0:
        return data, None
    episodes = np.unique(data.episodes)
    rng = np.random.default_rng(seed + 7919)
    held = rng.random(episodes.size) < fraction
    if held.all() or not held.any():
        return data, None
    mask = np.isin(data.episodes, episodes[held])
    return data.subset(~mask), data.subset(mask)


def bootstrap_episodes(data: Transitions, seed: int) -> Transitions:
    """A resample of whole episodes with replacement, as many as there are, renumbered so each copy is its own
    episode (q is estimated within episodes)."""
    _, first, counts = np.unique(data.episodes, return_index=True, return_counts=True)
    draws = np.random.default_rng(seed + 15485863).integers(0, first.size, first.size)
    lengths = counts[draws]
    offsets = np.repeat(np.cumsum(lengths) - lengths, lengths)
    rows = np.repeat(first[draws], lengths) + np.arange(lengths.sum()) - offsets
    return replace(data.subset(rows), episodes=np.repeat(np.arange(first.size), lengths))


def _support(data: Transitions, count: int, seed: int) -> np.ndarray:
    """Support states of the projected integral: a seeded subsample of logged states."""
    states = np.concatenate([data.states, data.next_states])
    idx = np.random.default_rng(seed + 104729).choice(len(states), min(count, len(states)), replace=False)
    return states[idx]


@dataclass
class Problem:
    """Everything an optimisation needs, built from config, data and seed alone."""

    cfg: dict[str, Any]
    models: list[PoemModel]
    kernels: KernelModel | None
    objective: EnsembleObjective
    holdout: EnsembleObjective | None
    actor: nn.Module
    spec: dict[str, Any]
    state_map: StateMap
    input_scale: Standardizer
    bic: dict[int, float]
    settings: OptimiserSettings
    fit_seconds: float


def fit_ensemble(cfg: dict[str, Any], data: Transitions, seed: int,
                 log: Callable[[str], None] = lambda _: None) -> tuple[list[PoemModel], dict[int, float]]:
    """The guard.ensemble mixtures (seeds seed + 1000·m, on bootstrap resamples if guard.ensemble_data says so),
    sharing the k the first one chose, and the first one's BIC scores."""
    sm = state_map_for(cfg)
    low, high = action_limits(cfg)
    settings = model_settings(cfg)
    members_n = max(1, cfg['guard']['ensemble'])
    resample = cfg['guard']['ensemble_data'] == 'bootstrap' and members_n > 1
    models: list[PoemModel] = []
    bic: dict[int, float] = {}
    for member in range(members_n):
        fit_data = bootstrap_episodes(data, seed + 1000 * member) if resample else data
        log(f'fitting mixture {member + 1}/{members_n} on {len(fit_data)} transitions'
            + (' (a bootstrap resample of the episodes)' if resample else ''))
        model, scores = fit_model(fit_data, sm, cfg['gamma'], settings, low, high, seed + 1000 * member)
        models.append(model)
        if member == 0 and settings.select_k == 'dp':
            log(f'Dirichlet process (truncated at {max(settings.components)}) chose k {model.k}')
        bic = bic or scores
        settings = replace(settings, components=(model.k,), select_k='bic')  # members share k
    return models, bic


def prepare(cfg: dict[str, Any], data: Transitions, seed: int,
            log: Callable[[str], None] = lambda _: None) -> Problem:
    """Fit the mixture(s), build objectives and an initial actor."""
    if len(data) == 0:
        raise DataError('no transitions to learn from')
    ds, da = system_dims(cfg)
    if data.state_dim != ds or data.action_dim != da:
        raise DataError(f'data has state/action dims {data.state_dim}/{data.action_dim}, '
                        f'config {cfg["system"]["name"]} expects {ds}/{da}')
    guard = cfg['guard']
    train, held = _split(data, guard['holdout_fraction'], seed)
    sm = state_map_for(cfg)
    low, high = action_limits(cfg)
    settings = model_settings(cfg)
    s0 = initial_states(cfg, data, seed)
    if cfg['method'] == 'nopg':
        return _prepare_nopg(cfg, data, sm, s0, seed, log)
    t0 = time.perf_counter()
    models, bic = fit_ensemble(cfg, train, seed, log)
    support = _support(train, cfg['transition']['support'], seed)
    members: list[Any] = [objective_for(cfg, m, s0, support, seed + i) for i, m in enumerate(models)]
    if cfg['method'] == 'semi':
        members = [SemiGradientObjective(m, torch.as_tensor(train.states)) for m in members]
    penalty = None
    if guard['density_weight'] > 0:
        judged = torch.as_tensor(np.concatenate([s0, support]))
        penalty = DensityPenalty(models[0], judged, density_floor(models[0], train, guard['density_quantile']),
                                 guard['density_weight'])
    objective = EnsembleObjective(members, guard['pessimism'], penalty)
    holdout = None
    if held is not None:
        k_h = max(2, min(models[0].k, len(held) // (4 * (models[0].layout.dim + 1))))
        log(f'fitting held-out mixture (k {k_h}) on {len(held)} transitions')
        hmodel, _ = fit_model(held, sm, cfg['gamma'], replace(settings, components=(k_h,), select_k='bic'),
                            low, high, seed + 555)
        holdout = EnsembleObjective([objective_for(cfg, hmodel, s0, _support(held, cfg['transition']['support'], seed),
                                                   seed + 99)])
    fit_seconds = time.perf_counter() - t0
    actor, spec, scale = make_actor(cfg, sm, data, seed)
    return Problem(cfg, models, None, objective, holdout, actor, spec, sm, scale, bic,
                   _optimiser_settings(cfg, data, seed), fit_seconds)


def _optimiser_settings(cfg: dict[str, Any], data: Transitions, seed: int) -> OptimiserSettings:
    """Adam settings, with the Ĵ range any policy could reach under the data's rewards."""
    rmin, rmax = float(data.rewards.min()), float(data.rewards.max())
    g = cfg['gamma']
    opt = cfg['optimizer']
    return OptimiserSettings(lr=opt['lr'], iterations=opt['iterations'], seed=seed,
                             eval_every=cfg['guard']['eval_every'], checkpoint_every=opt['checkpoint_every'],
                             j_bounds=(rmin / (1 - g), rmax / (1 - g)))


def _prepare_nopg(cfg: dict[str, Any], data: Transitions, sm: StateMap, s0: np.ndarray, seed: int,
                  log: Callable[[str], None]) -> Problem:
    """NOPG's kernel model over every transition, behind the same optimiser (no ensemble, guard or held-out split)."""
    t0 = time.perf_counter()
    log(f'NOPG: cross-validating kernel bandwidths on {len(data)} transitions')
    kernels = fit_kernel_model(data, sm, kernel_settings(cfg))
    log(f'NOPG: state bandwidths {np.round(kernels.state_bw.numpy(), 4).tolist()}, '
        f'action {np.round(kernels.action_bw.numpy(), 4).tolist()}; P is {kernels.n} x {kernels.n}')
    objective = EnsembleObjective([KernelObjective(kernels, torch.as_tensor(s0), cfg['gamma'])])
    fit_seconds = time.perf_counter() - t0
    actor, spec, scale = make_actor(cfg, sm, data, seed)
    return Problem(cfg, [], kernels, objective, None, actor, spec, sm, scale, {},
                   _optimiser_settings(cfg, data, seed), fit_seconds)


def _write_json(path: Path, obj: Any) -> None:
    """JSON file via rename."""
    tmp = path.with_suffix(path.suffix + '.tmp')
    tmp.write_text(json.dumps(obj, indent=2, default=float))
    os.replace(tmp, path)


def planned_steps(cfg: dict[str, Any]) -> int:
    """Gradient steps a fit of this config runs: baselines.steps for a d3rlpy baseline, else optimizer.iterations."""
    return cfg['baselines']['steps'] if cfg['method'] in OFFLINE_RL else cfg['optimizer']['iterations']


def progress_figures(row: dict[str, Any]) -> dict[str, float]:
    """What progress displays show of a metrics row: Ĵ and |∇| of an optimiser step, or a baseline's losses."""
    if 'j_hat' in row:
        return {'j_hat': row['j_hat'], 'grad_norm': row['grad_norm']}
    return {k: v for k, v in row.items() if k.endswith('loss')}


def _streamer(metrics: Any, on_iteration: Callable[[dict[str, Any]], None] | None) -> Callable[[dict[str, Any]], None]:
    """A callback that appends each metrics row to the open metrics.jsonl at once, then passes it on."""
    def record(row: dict[str, Any]) -> None:
        metrics.write(json.dumps(row, default=float) + '\n')
        metrics.flush()
        if on_iteration is not None:
            on_iteration(row)
    return record


def fit_run(cfg: dict[str, Any], data: Transitions, out: Path, seed: int,
            log: Callable[[str], None] = lambda _: None,
            on_iteration: Callable[[dict[str, Any]], None] | None = None,
            should_stop: Callable[[], bool] | None = None,
            sources: list[str] | None = None) -> dict[str, Any]:
    """The whole offline job into a run directory; returns the summary (also summary.json).

    metrics.jsonl is streamed while optimising and rewritten whole at the end, so a resumed fit
    ends with every iteration once.
    """
    out = Path(out)
    if out.exists():
        raise RunError(f'run directory {out} exists already; choose another --out or remove it')
    if cfg['method'] in OFFLINE_RL:
        return _fit_offline_run(cfg, data, out, seed, log, on_iteration, should_stop, sources)
    partial = out.with_name(out.name + '.partial')
    partial.mkdir(parents=True, exist_ok=True)
    problem = prepare(cfg, data, seed, log)
    (partial / 'config.yaml').write_text(dump_config(cfg))
    if problem.kernels is not None:
        np.savez(partial / 'kernels.npz', state_bandwidth=problem.kernels.state_bw.numpy(),
                 action_bandwidth=problem.kernels.action_bw.numpy())
    else:
        np.savez(partial / 'mixture.npz', **problem.models[0].to_numpy())
    metrics = open(partial / 'metrics.jsonl', 'w')
    record = _streamer(metrics, on_iteration)
    t0 = time.perf_counter()
    try:
        result: OptimisationResult = optimise(problem.actor, problem.objective, problem.settings, problem.holdout,
                                              partial / 'checkpoint.pt', record, should_stop)
    finally:
        metrics.close()
    if should_stop is not None and should_stop():
        raise InterruptedError('fit stopped before it finished; the partial run can resume')
    opt_seconds = time.perf_counter() - t0
    tmp = partial / 'metrics.jsonl.tmp'
    tmp.write_text(''.join(json.dumps(row, default=float) + '\n' for row in result.history))
    os.replace(tmp, partial / 'metrics.jsonl')
    problem.actor.load_state_dict(result.best_state)
    j_final = problem.objective.evaluate(problem.actor)[0]
    save_state(problem.actor, problem.spec, problem.state_map, problem.input_scale, partial / 'actor.state.pt')
    export_actor(problem.actor, problem.spec['state_dim'], partial / 'actor.pt2')
    mixture = problem.models[0] if problem.models else None
    summary = {
        'method': cfg['method'], 'seed': seed, 'system': cfg['system']['name'], 'transitions': len(data),
        'episodes': data.num_episodes, 'sources': sources or [],
        'components': mixture.k if mixture is not None else problem.kernels.n,
        'bic': {str(k): v for k, v in problem.bic.items()}, 'ensemble': max(1, len(problem.models)),
        'integral': cfg['transition']['integral'] if mixture is not None else 'kernel (deterministic s′)',
        'gamma': cfg['gamma'],
        'mixture_seconds': problem.fit_seconds, 'optimise_seconds': opt_seconds,
        'seconds_per_iteration': opt_seconds / max(1, len(result.history)),
        'iterations': len(result.history), 'rejected_steps': result.rejected_steps,
        'selected_iteration': result.best_iteration, 'selection_score': result.best_score,
        'selected_by': 'holdout' if problem.holdout is not None else 'last',
        'j_hat': j_final, 'j_hat_last_iterate': result.final_j_hat,
        'mixture_converged': bool(mixture.mixture.converged) if mixture is not None else True,
        'em_iterations': len(mixture.mixture.history) if mixture is not None else 0,
        'peak_rss_mb': resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0,
    }
    if problem.spec['kind'] == 'linear':
        summary['gain'] = problem.actor.matrix().detach().reshape(-1).tolist()
    _finish_run(partial, out, summary)
    if not math.isfinite(summary['j_hat']):
        log('warning: final Ĵ is not finite')
    return summary


def _finish_run(partial: Path, out: Path, summary: dict[str, Any]) -> None:
    """Write summary.json, drop the checkpoint and rename RUN.partial to RUN."""
    _write_json(partial / 'summary.json', summary)
    ckpt = partial / 'checkpoint.pt'
    if ckpt.exists():
        ckpt.unlink()
    if out.exists():
        shutil.rmtree(partial)
        raise RunError(f'run directory {out} appeared while fitting')
    os.replace(partial, out)


def _fit_offline_run(cfg: dict[str, Any], data: Transitions, out: Path, seed: int, log: Callable[[str], None],
                     on_iteration: Callable[[dict[str, Any]], None] | None, should_stop: Callable[[], bool] | None,
                     sources: list[str] | None) -> dict[str, Any]:
    """A d3rlpy baseline into the same run directory (d3rlpy.d3 in place of the mixture; Ĵ does not exist)."""
    from poem_ros.baselines import offline_rl as orl
    d3rlpy = orl.require_d3rlpy()
    if len(data) == 0:
        raise DataError('no transitions to learn from')
    sm = state_map_for(cfg)
    base = cfg['baselines']
    low, high = orl.action_box(data, *action_limits(cfg))
    log(f"{cfg['method']}: d3rlpy {d3rlpy.__version__} defaults, {base['steps']} gradient steps on "
        f'{len(data)} transitions, actions scaled from {low.tolist()} … {high.tolist()} to [-1, 1]')
    partial = out.with_name(out.name + '.partial')
    if partial.exists():
        shutil.rmtree(partial)  # d3rlpy cannot resume a fit: start the partial run afresh
    partial.mkdir(parents=True)
    (partial / 'config.yaml').write_text(dump_config(cfg))
    d3rlpy.seed(seed)
    dataset, rows = orl.d3rlpy_dataset(data, sm)
    algo = orl.make_algorithm(cfg['method'], low, high)
    with open(partial / 'metrics.jsonl', 'w') as metrics:
        t0 = time.perf_counter()
        history = orl.train(algo, dataset, base['steps'], base['steps_per_epoch'], _streamer(metrics, on_iteration),
                            should_stop)
        seconds = time.perf_counter() - t0
    if should_stop is not None and should_stop():
        raise InterruptedError('fit stopped before it finished')
    orl.save_algorithm(algo, partial / 'd3rlpy.d3')
    export_actor(orl.greedy_actor(algo, sm, low, high), data.state_dim, partial / 'actor.pt2')
    steps = history[-1]['iteration'] if history else 0
    summary = {
        'method': cfg['method'], 'seed': seed, 'system': cfg['system']['name'], 'transitions': len(data),
        'episodes': data.num_episodes, 'd3rlpy_episodes': rows.episodes, 'sources': sources or [],
        'components': orl.parameter_count(algo), 'd3rlpy': d3rlpy.__version__,
        'algorithm_config': json.loads(algo.config.serialize()), 'gamma': algo.config.gamma,
        'mixture_seconds': 0.0, 'optimise_seconds': seconds, 'seconds_per_iteration': seconds / max(1, steps),
        'iterations': steps, 'selected_iteration': steps, 'selected_by': 'last', 'j_hat': None,
        'peak_rss_mb': resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0,
    }
    _finish_run(partial, out, summary)
    return summary
