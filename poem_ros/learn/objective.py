"""
The one objective `poem fit` ascends, built once for fit, gradcheck, value and bench alike.

A builder turns the sections it reads (:mod:`poem_ros.learn.sections`), transitions and a seed into
a :class:`Problem`: the model(s) fitted on the training split, the pessimistic ensemble objective
with its density penalty, the held-out objective, µ0, the support states and an initial actor.
POEM's mixture and NOPG's kernels are built here, the averager and the rollout method in their own
modules; :func:`~poem_ros.learn.estimators.build_objective` picks the method's builder from the
registry. The checks judge this very object, so they measure what the fit optimises. The true
system is never consulted here.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field, replace
import time
from typing import Any, TYPE_CHECKING

import numpy as np
from poem_ros.core.dataset import Transitions
from poem_ros.core.guards import density_floor, DensityPenalty
from poem_ros.core.model import fit_model, PoemModel
from poem_ros.core.nopg import fit_kernel_model, KernelObjective
from poem_ros.core.optimise import OptimiserSettings
from poem_ros.core.poem import EnsembleObjective, Objective, SemiGradientObjective
from poem_ros.core.policies import build_actor
from poem_ros.core.representation import Standardizer, StateMap
from poem_ros.core.transition import make_integral
from poem_ros.envs.base import System
from poem_ros.envs.systems import make_system
from poem_ros.errors import DataError
from poem_ros.learn.seeds import Seeds
import torch
from torch import nn

if TYPE_CHECKING:
    from poem_ros.core.settings import TransitionSettings
    from poem_ros.learn.sections import ReadsModelSections, ReadsProblemSections
    from poem_ros.learn.settings import GuardSettings, OptimizerSettings, PolicySettings

__all__ = [
    'Problem',
    'model_size_of',
    'state_map_of',
    'build_mixture_problem',
    'build_kernel_problem',
    'fit_ensemble',
    'initial_states',
    'make_actor',
    'actor_spec',
    'member_objective',
    'split_episodes',
    'bootstrap_episodes',
    'support_states',
    'Log',
    'no_log',
    'check_dims',
    'optimiser_settings',
    'whole_data_use',
]

Log = Callable[[str], None]


def no_log(_: str) -> None:
    """Drop a log line: the log of a caller that wants none."""


@dataclass(kw_only=True)
class Problem:
    """
    Everything an optimisation needs, built from setup, data and seed alone.

    ``initial_states`` are µ0's states; ``model_files`` the arrays the run directory keeps of the
    model (file name → arrays); ``model_size`` counts the model in ``model_size_unit`` (a mixture's
    components, NOPG's kernels); ``model_summary`` what else summary.json says of it;
    ``data_used`` which data and guard the objective has; ``candidates`` the actors (label,
    weights) the builder considered before the one it starts from (what ``poem fit --judge``
    scores beside the iterates).
    """

    setup: ReadsProblemSections
    system: System
    initial_states: np.ndarray
    objective: EnsembleObjective
    holdout: EnsembleObjective | None
    actor: nn.Module
    spec: dict[str, Any]
    state_map: StateMap
    input_scale: Standardizer
    settings: OptimiserSettings
    fit_seconds: float
    model_files: dict[str, dict[str, np.ndarray]]
    model_size: int
    model_size_unit: str
    model_summary: dict[str, Any]
    data_used: dict[str, Any] = field(default_factory=dict)
    models: list[PoemModel] = field(default_factory=list)
    candidates: list[tuple[str, dict[str, torch.Tensor]]] = field(default_factory=list)


def model_size_of(problem: Problem) -> dict[str, Any]:
    """
    Return the model's size as the reports show it: model_size, its unit and, of a mixture, k.

    ``components`` only where the model is a mixture (the summary's own key), so a report never
    calls NOPG's kernels components.
    """
    out: dict[str, Any] = {'model_size': problem.model_size,
                           'model_size_unit': problem.model_size_unit}
    if 'components' in problem.model_summary:
        out['components'] = problem.model_summary['components']
    return out


def state_map_of(setup: ReadsModelSections) -> StateMap:
    """
    Return the mixture's and the actor's view of the system's raw state.

    Under mixture.representation.
    """
    return make_system(setup).state_map(setup.mixture.representation)


def initial_states(
    system: System, data: Transitions | None, seed: int, count: int = 256
) -> np.ndarray:
    """
    Return the states µ0 averages over: the system's initial_state.

    Fixed points, a seeded sample of the box, or data episode starts.
    """
    ds = system.state_dim
    init = system.sections.initial_state
    rng = np.random.default_rng(Seeds(seed).initial_states())
    if init.kind == 'fixed':
        return np.asarray(init.value, dtype=np.float64).reshape(-1, ds)
    if init.kind == 'uniform':
        return rng.uniform(init.low, init.high, size=(count, ds))
    if data is None:
        raise DataError("initial_state.kind 'data' needs transitions")
    starts = data.states[data.episode_starts]
    if len(starts) > count:
        starts = starts[rng.choice(len(starts), count, replace=False)]
    return starts


def actor_spec(system: System, pol: PolicySettings, gain: tuple[float, ...]) -> dict[str, Any]:
    """
    Return the JSON hyper-parameters of the actor the ``policy`` section configures.

    ``gain``: behavior.gain, the linear actor's first gain where policy.init_gain is empty.
    """
    ds, da = system.state_dim, system.action_dim
    limit = ((system.action_high - system.action_low) / 2).tolist() if system.bounded else None
    mid = (system.action_high + system.action_low) / 2 if system.bounded else np.zeros(da)
    init = pol.init_gain or (gain if len(gain) == ds * da else (0.0,) * ds * da)
    return {
        'kind': pol.kind,
        'state_dim': ds,
        'action_dim': da,
        'hidden': list(pol.hidden),
        'activation': pol.activation,
        'limit': limit,
        'centre': mid.tolist() if np.any(mid) else None,
        'structure': pol.gain_structure,
        'init_gain': list(init),
        'offset': pol.offset,
    }


def make_actor(system: System, pol: PolicySettings, gain: tuple[float, ...], state_map: StateMap,
               data: Transitions, seed: int) -> tuple[nn.Module, dict[str, Any], Standardizer]:
    """
    Return a freshly initialised actor whose input scaling comes from the data.

    ``pol`` the ``policy`` section, ``gain`` the behaviour's (``behavior.gain``). Torch is seeded
    with ``seed``.
    """
    torch.manual_seed(seed)
    scale = Standardizer.fit(state_map.forward(torch.as_tensor(data.states)))
    spec = actor_spec(system, pol, gain)
    return build_actor(spec, state_map, scale), spec, scale


def member_objective(
    tr: TransitionSettings, gamma: float, model: PoemModel, s0: np.ndarray, support: np.ndarray,
    seed: int
) -> Objective:
    """One model's Ĵ with the ``transition`` section's integral (its nodes drawn from ``seed``)."""
    integral = make_integral(tr.integral, model, tr.samples, seed, torch.as_tensor(support))
    return Objective(model, integral, torch.as_tensor(s0), gamma)


def split_episodes(
    data: Transitions, fraction: float, seed: int
) -> tuple[Transitions, Transitions | None]:
    """
    Train/held-out split by whole episodes.

    None held out when the fraction is 0 or takes all or none.
    """
    if fraction <= 0:
        return data, None
    episodes = np.unique(data.episodes)
    held = np.random.default_rng(Seeds(seed).split()).random(episodes.size) < fraction
    if held.all() or not held.any():
        return data, None
    mask = np.isin(data.episodes, episodes[held])
    return data.subset(~mask), data.subset(mask)


def bootstrap_episodes(data: Transitions, seed: int) -> Transitions:
    """
    Return a resample of whole episodes with replacement, as many as there are.

    Renumbered so each copy is its own episode (q is estimated within episodes); ``seed`` is the
    member's bootstrap stream.
    """
    _, first, counts = np.unique(data.episodes, return_index=True, return_counts=True)
    draws = np.random.default_rng(seed).integers(0, first.size, first.size)
    lengths = counts[draws]
    offsets = np.repeat(np.cumsum(lengths) - lengths, lengths)
    rows = np.repeat(first[draws], lengths) + np.arange(lengths.sum()) - offsets
    return replace(data.subset(rows), episodes=np.repeat(np.arange(first.size), lengths))


def support_states(data: Transitions, count: int, seed: int) -> np.ndarray:
    """
    Support states of the projected integral.

    A seeded subsample of the logged states and next states.
    """
    states = np.concatenate([data.states, data.next_states])
    idx = np.random.default_rng(Seeds(seed).support()).choice(
        len(states), min(count, len(states)), replace=False
    )
    return states[idx]


def fit_ensemble(system: System, setup: ReadsModelSections, data: Transitions, seed: int,
                 log: Log = no_log) -> tuple[list[PoemModel], dict[int, float]]:
    """
    Return the guard.ensemble mixtures (on bootstrap resamples if guard.ensemble_data says so).

    Sharing the k the first one chose, and the first one's BIC scores.
    """
    sm = system.state_map(setup.mixture.representation)
    seeds = Seeds(seed)
    settings = setup.mixture
    members_n = setup.guard.ensemble
    resample = setup.guard.ensemble_data == 'bootstrap' and members_n > 1
    models: list[PoemModel] = []
    bic: dict[int, float] = {}
    for member in range(members_n):
        fit_data = bootstrap_episodes(data, seeds.bootstrap(member)) if resample else data
        log(f'fitting mixture {member + 1}/{members_n} on {len(fit_data)} transitions'
            + (' (a bootstrap resample of the episodes)' if resample else ''))
        model, scores = fit_model(
            fit_data,
            sm,
            setup.gamma,
            settings,
            system.action_low,
            system.action_high,
            seeds.mixture(member),
            setup.qvalue,
            em_lines(log),
        )
        models.append(model)
        if member == 0 and settings.select_k == 'dp':
            log(f'Dirichlet process (truncated at {max(settings.components)}) chose k {model.k}')
        bic = bic or scores
        settings = replace(settings, components=(model.k,), select_k='bic')  # members share k
    return models, bic


def em_lines(log: Log, every: int = 50) -> Callable[[int, float], None]:
    """
    Return EM's progress as a log line every ``every`` iterations.

    A fit of many components takes minutes there.
    """
    def said(iteration: int, log_likelihood: float) -> None:
        """Log EM's mean log-likelihood on every ``every``-th iteration."""
        if iteration % every == 0:
            log(f'EM iteration {iteration}: mean log-likelihood {log_likelihood:.5g}')
    return said


def check_dims(system: System, data: Transitions) -> None:
    """Refuse empty data and data of other dimensions than the system's."""
    if len(data) == 0:
        raise DataError('no transitions to learn from')
    if data.state_dim != system.state_dim or data.action_dim != system.action_dim:
        raise DataError(f'data has state/action dims {data.state_dim}/{data.action_dim}, '
                        f'config {system.name} expects {system.state_dim}/{system.action_dim}')


def whole_data_use(method: str, data: Transitions, s0: np.ndarray,
                   support: int) -> dict[str, Any]:
    """Return what summary.json says a one-model objective on all the data used."""
    return {
        'transitions': len(data),
        'train_transitions': len(data),
        'held_out_transitions': 0,
        'initial_states': len(s0),
        'support_states': support,
        'ensemble': 1,
        'pessimism': 0.0,
        'density_weight': 0.0,
        'method': method,
    }


def optimiser_settings(opt: OptimizerSettings, guard: GuardSettings, g: float, data: Transitions,
                       seed: int) -> OptimiserSettings:
    """
    Adam settings of the ``optimizer`` section, guard.eval_every, γ ``g``.

    With the Ĵ range any policy could reach under the data's rewards.
    """
    rmin, rmax = float(data.rewards.min()), float(data.rewards.max())
    return OptimiserSettings(
        lr=opt.lr,
        iterations=opt.iterations,
        seed=Seeds(seed).optimiser(),
        eval_every=guard.eval_every,
        checkpoint_every=opt.checkpoint_every,
        j_bounds=(rmin / (1 - g), rmax / (1 - g)),
    )


def build_mixture_problem(setup: ReadsProblemSections, data: Transitions, seed: int,
                          log: Log = no_log, semi: bool = False) -> Problem:
    """
    Build POEM's objective: mixture(s) on the training split, ensemble, held-out.

    The pessimistic ensemble objective with its density penalty, and the held-out objective;
    ``semi`` ascends each member by the semi-gradient of its critic instead.
    """
    system = make_system(setup)
    check_dims(system, data)
    guard, seeds = setup.guard, Seeds(seed)
    train, held = split_episodes(data, guard.holdout_fraction, seed)
    sm = system.state_map(setup.mixture.representation)
    s0 = initial_states(system, data, seed)
    t0 = time.perf_counter()
    models, bic = fit_ensemble(system, setup, train, seed, log)
    support = support_states(train, setup.transition.support, seed)
    members: list[Any] = [
        member_objective(setup.transition, setup.gamma, m, s0, support, seeds.integral(i))
        for i, m in enumerate(models)
    ]
    if semi:
        members = [SemiGradientObjective(m, torch.as_tensor(train.states)) for m in members]
    penalty = None
    if guard.density_weight > 0:
        judged = torch.as_tensor(np.concatenate([s0, support]))
        penalty = DensityPenalty(
            models[0],
            judged,
            density_floor(models[0], train, guard.density_quantile),
            guard.density_weight,
        )
    objective = EnsembleObjective(members, guard.pessimism, penalty)
    holdout = None
    if held is not None:
        k_h = max(2, min(models[0].k, len(held) // (4 * (models[0].layout.dim + 1))))
        log(f'fitting held-out mixture (k {k_h}) on {len(held)} transitions')
        hmodel, _ = fit_model(
            held,
            sm,
            setup.gamma,
            replace(setup.mixture, components=(k_h,), select_k='bic'),
            system.action_low,
            system.action_high,
            seeds.holdout_mixture(),
            setup.qvalue,
        )
        holdout = EnsembleObjective([
            member_objective(
                setup.transition,
                setup.gamma,
                hmodel,
                s0,
                support_states(held, setup.transition.support, seed),
                seeds.holdout_integral(),
            )
        ])
    fit_seconds = time.perf_counter() - t0
    actor, spec, scale = make_actor(system, setup.policy, setup.behavior.gain, sm, data,
                                    seeds.actor())
    first = models[0]
    summary = {
        'components': first.k,
        'bic': {str(k): v for k, v in bic.items()},
        'ensemble': len(models),
        'integral': setup.transition.integral,
        'mixture_converged': bool(first.mixture.converged),
        'em_iterations': len(first.mixture.history),
    }
    used = {'transitions': len(data), 'train_transitions': len(train),
            'held_out_transitions': 0 if held is None else len(held), 'initial_states': len(s0),
            'support_states': len(support), 'ensemble': len(models), 'pessimism': guard.pessimism,
            'density_weight': guard.density_weight, 'method': setup.method}
    return Problem(setup=setup, system=system, initial_states=s0, objective=objective,
                   holdout=holdout, actor=actor, spec=spec, state_map=sm, input_scale=scale,
                   settings=optimiser_settings(setup.optimizer, setup.guard, setup.gamma, data,
                                               seed),
                   fit_seconds=fit_seconds,
                   model_files={'mixture.npz': first.to_numpy()}, model_size=first.k,
                   model_size_unit='components', model_summary=summary, data_used=used,
                   models=models)


def build_kernel_problem(setup: ReadsProblemSections, data: Transitions, seed: int,
                         log: Log = no_log) -> Problem:
    """
    Build NOPG's kernel model over every transition, behind the same optimiser.

    No ensemble, guard or held-out split.
    """
    system = make_system(setup)
    check_dims(system, data)
    sm = system.state_map(setup.mixture.representation)
    s0 = initial_states(system, data, seed)
    t0 = time.perf_counter()
    log(f'NOPG: cross-validating kernel bandwidths on {len(data)} transitions')
    kernels = fit_kernel_model(data, sm, setup.nopg)
    log(
        f'NOPG: state bandwidths {np.round(kernels.state_bw.numpy(), 4).tolist()}, '
        f'action {np.round(kernels.action_bw.numpy(), 4).tolist()}; P is {kernels.n} x {kernels.n}'
    )
    objective = EnsembleObjective([KernelObjective(kernels, torch.as_tensor(s0), setup.gamma)])
    fit_seconds = time.perf_counter() - t0
    actor, spec, scale = make_actor(system, setup.policy, setup.behavior.gain, sm, data,
                                    Seeds(seed).actor())
    files = {'kernels.npz': {'state_bandwidth': kernels.state_bw.numpy(),
                             'action_bandwidth': kernels.action_bw.numpy()}}
    summary = {
        'bic': {},
        'ensemble': 1,
        'integral': 'kernel (deterministic s′)',
        'mixture_converged': True,
        'em_iterations': 0,
    }
    used = whole_data_use(setup.method, data, s0, 0)
    return Problem(setup=setup, system=system, initial_states=s0, objective=objective,
                   holdout=None, actor=actor, spec=spec, state_map=sm, input_scale=scale,
                   settings=optimiser_settings(setup.optimizer, setup.guard, setup.gamma, data,
                                               seed),
                   fit_seconds=fit_seconds,
                   model_files=files, model_size=kernels.n, model_size_unit='kernels',
                   model_summary=summary, data_used=used)
