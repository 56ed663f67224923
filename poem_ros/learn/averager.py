"""
Averager POEM's :class:`~poem_ros.learn.objective.Problem` (docs/method.md §11).

Every choice a rule from the data.

k_g by held-out one-step error of f̂; K = min(averager.centres, distinct states / 2); h =
averager.bandwidth × the median centre spacing; τ so that the median logged state leaks
averager.unknown_leak to the unknown state; H so that one backup's extreme actions land about a
centre spacing apart; the input guard where the data's action variety is low. Each choice is logged
in one line with its reason and kept in summary.json. The actor starts from value iteration at the
centres, distilled by regression; the one optimiser finishes it with the exact gradient.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
import time
from typing import Any, TYPE_CHECKING

import numpy as np
from poem_ros.core.averager import (action_box, action_reach, action_variety, AveragerObjective,
                                    candidate_actions, CentreBasis, choose_steps, choose_tau,
                                    distil, fit_centres, value_iteration)
from poem_ros.core.dataset import Transitions
from poem_ros.core.local_dynamics import (choose_components, fit_local_dynamics, LocalDynamics,
                                          spread_actions)
from poem_ros.core.mixture import EMSettings
from poem_ros.core.optimise import OptimiserSettings
from poem_ros.core.poem import EnsembleObjective
from poem_ros.envs.systems import make_system
from poem_ros.errors import DataError
from poem_ros.learn.objective import (check_dims, initial_states, Log, make_actor, no_log,
                                      optimiser_settings, Problem, split_episodes, whole_data_use)
from poem_ros.learn.seeds import Seeds
import torch

if TYPE_CHECKING:
    from poem_ros.core.representation import StateMap
    from poem_ros.core.settings import MixtureSettings
    from poem_ros.envs.base import System
    from poem_ros.learn.sections import ReadsProblemSections
    from poem_ros.learn.settings import AveragerSettings

__all__ = ['build_averager_problem', 'averager_dynamics', 'choice_split', 'choose_dynamics',
           'dynamics_arrays', 'dynamics_summary', 'em_settings', 'J_HAT_PESSIMISTIC']

J_HAT_PESSIMISTIC = (
    'a pessimistic score, not a value: states far from every logged state count as the unknown '
    'state, which pays the worst logged reward forever'
)
"""What averager POEM's Ĵ is, wherever it is shown (docs/method.md §11: a pessimistic score)."""


def choice_split(
    data: Transitions, fraction: float, seed: int
) -> tuple[Transitions, Transitions]:
    """
    Train/held-out split for choosing k_g.

    By whole episodes, or by transitions when there is one episode.
    """
    train, held = split_episodes(data, fraction, seed)
    if held is not None:
        return train, held
    held_rows = np.random.default_rng(Seeds(seed).split()).random(len(data)) < fraction
    return data.subset(~held_rows), data.subset(held_rows)


def averager_dynamics(
    system: System, setup: ReadsProblemSections, data: Transitions, seed: int, log: Log = no_log
) -> tuple[LocalDynamics, dict[str, Any]]:
    """f̂ of averager POEM, k_g chosen from averager.components; what was chosen, why."""
    av = setup.averager
    return choose_dynamics(system, system.state_map(setup.mixture.representation), setup.mixture,
                           data, seed, av.components, av.holdout_fraction, 'averager', log)


def em_settings(ms: MixtureSettings, seed: int) -> EMSettings:
    """Return EM's settings of the ``mixture`` section, full covariances, seeded by ``seed``."""
    return EMSettings(None, ms.ridge, ms.tol, ms.max_iter, ms.kmeans_init, seed,
                      shard_rows=ms.shard_rows or None, engine=ms.engine, workers=ms.workers)


def choose_dynamics(
    system: System,
    sm: StateMap,
    ms: MixtureSettings,
    data: Transitions,
    seed: int,
    components: tuple[int, ...],
    holdout_fraction: float,
    label: str,
    log: Log = no_log,
    keep: dict[int, LocalDynamics] | None = None,
) -> tuple[LocalDynamics, dict[str, Any]]:
    """
    f̂ by local linear experts, k_g the candidate of lowest held-out one-step error.

    What was chosen, why (logged as ``label``); ``keep`` receives the candidates' f̂ of the
    training split where there was one (:func:`choice_split`). EM runs with the ``mixture``
    section's settings, over the state map ``sm`` of the system.
    """
    em = em_settings(ms, Seeds(seed).mixture())
    low, high = system.action_low, system.action_high
    candidates = sorted(set(components))
    errors: dict[int, float] = {}
    if len(candidates) > 1:
        train, held = choice_split(data, holdout_fraction, seed)
        k_g, errors = choose_components(train, held, sm, candidates, low, high, em, keep)
        why = (f'lowest held-out one-step error of f̂ ({len(held)} held-out transitions): '
               + ', '.join(f'k {k}: {e:.4g}' for k, e in errors.items()))
    else:
        k_g, why = candidates[0], f'{label}.components names one k'
    log(f'{label}: k_g {k_g} — {why}')
    dynamics = fit_local_dynamics(data, sm, k_g, low, high, em)
    return dynamics, {
        'value': k_g,
        'why': why,
        'heldout_error': {str(k): e for k, e in errors.items()},
    }


@dataclass
class _Basis:
    """The state basis and the figures its rules were computed from."""

    basis: CentreBasis
    centres: np.ndarray
    spacing: float
    chosen: dict[str, Any]


def _state_basis(av: AveragerSettings, z: np.ndarray, seed: int, log: Log) -> _Basis:
    """K centres of the logged states, h and τ by their rules."""
    count = min(av.centres, len(np.unique(z, axis=0)) // 2)
    if count < 2:
        raise DataError(
            f'{len(z)} transitions hold too few distinct states for a centre basis (need 4)'
        )
    centres, h, spacing = fit_centres(z, count, Seeds(seed).support(), av.bandwidth)
    log(f'averager: K {count} centres (min(averager.centres {av.centres}, distinct states / 2)), '
        f'h {h:.4g} ({av.bandwidth} × median centre spacing {spacing:.4g})')
    basis = CentreBasis(torch.as_tensor(centres), h, av.neighbours, 0.0)
    if av.tau == 'auto':
        basis.tau = choose_tau(z, basis, av.unknown_leak)
        tau_why = (
            f'the median logged state leaks {av.unknown_leak:g} of its weight to the unknown state'
        )
    else:
        basis.tau, tau_why = float(av.tau), 'averager.tau'
    log(f'averager: τ {basis.tau:.3g} — {tau_why}')
    chosen = {
        'K': {'value': count, 'why': f'min(averager.centres {av.centres}, distinct states / 2)'},
        'h': {'value': h, 'why': f'{av.bandwidth} × median centre spacing {spacing:.6g}'},
        'tau': {'value': basis.tau, 'why': tau_why},
        'neighbours': basis.neighbours,
    }
    return _Basis(basis, centres, spacing, chosen)


def _backup_steps(av: AveragerSettings, dynamics: LocalDynamics, states: np.ndarray,
                  spacing: float, box: tuple[np.ndarray, np.ndarray],
                  log: Log) -> tuple[int, dict[str, Any]]:
    """H by its rule (or averager.steps)."""
    if av.steps == 'auto':
        reach = action_reach(dynamics, states, *box)
        steps = choose_steps(spacing, reach, av.max_steps, av.reach_spacings)
        why = (
            f'⌈{av.reach_spacings:g} × centre spacing {spacing:.4g} / one-step action reach'
            f' {reach:.4g}⌉, in 1 … {av.max_steps}'
        )
    else:
        steps, why = int(av.steps), 'averager.steps'
    log(f'averager: H {steps} — {why}')
    return steps, {'value': steps, 'why': why}


def _input_guard(
    av: AveragerSettings,
    system: System,
    data: Transitions,
    dynamics: LocalDynamics,
    z: np.ndarray,
    count: int,
    box: tuple[np.ndarray, np.ndarray],
    seed: int,
    log: Log,
) -> tuple[CentreBasis | None, dict[str, Any]]:
    """
    Return the input guard's basis over logged (z(φ(s)), z(a)), or None.

    There is one where averager.input_guard (auto: low action variety) asks for one: discrete
    actions spread over their bins; h and τ by the state basis's rules, τ with input_leak.
    """
    variety = action_variety(z, data.actions, *box, Seeds(seed).support())
    on = av.input_guard == 'always' or (av.input_guard == 'auto' and variety < av.variety_floor)
    why = (f'averager.input_guard {av.input_guard}' if av.input_guard != 'auto' else
           f"action variety {variety:.3g} {'<' if on else '≥'} variety_floor {av.variety_floor:g}")
    if not on:
        log(f'averager: input guard off — {why}')
        return None, {'value': False, 'why': why, 'action_variety': variety}
    actions = torch.as_tensor(
        spread_actions(data, system.action_low, system.action_high, Seeds(seed).mixture())
    )
    with torch.no_grad():
        x = torch.cat([torch.as_tensor(z), dynamics.action_scale(actions)], dim=1).numpy()
    centres, h, spacing = fit_centres(x, count, Seeds(seed).support() + 1, av.bandwidth)
    basis = CentreBasis(torch.as_tensor(centres), h, av.neighbours, 0.0)
    basis.tau = choose_tau(x, basis, av.input_leak)
    why += (
        f'; {count} centres of the logged (s, a), h {h:.4g} ({av.bandwidth} × spacing'
        f' {spacing:.4g}), τ {basis.tau:.3g} (the median logged input leaks {av.input_leak:g})'
    )
    log(f'averager: input guard on — {why}')
    return basis, {'value': True, 'why': why, 'action_variety': variety, 'h': h, 'tau': basis.tau}


def _initialise(
    av: AveragerSettings,
    member: AveragerObjective,
    actor: torch.nn.Module,
    data: Transitions,
    z: np.ndarray,
    box: tuple[np.ndarray, np.ndarray],
    seed: int,
    log: Log,
) -> dict[str, Any]:
    """
    Run value iteration at the centres and distil its greedy actions into the actor.

    Over candidate actions; ``z`` are the logged states in the basis's coordinates.
    """
    if av.distil_steps == 0:
        return {'distil_steps': 0}
    cands = candidate_actions(
        member.basis.centres.numpy(),
        z,
        data.actions,
        *box,
        av.action_levels,
        Seeds(seed).policies(),
    )
    greedy, v_star, sweeps = value_iteration(member, cands)
    mse = distil(actor, member.centres_raw, torch.as_tensor(greedy), av.distil_steps, av.distil_lr,
                 Seeds(seed).actor())
    log(
        f'averager: value iteration at the centres over {cands.shape[1]} candidate actions'
        f' ({sweeps} sweeps), distilled into the actor in {av.distil_steps} steps (mse {mse:.4g})'
    )
    return {
        'distil_steps': av.distil_steps,
        'value_iteration_sweeps': sweeps,
        'candidate_actions': int(cands.shape[1]),
        'distil_mse': mse,
        'value_iteration_j': (
            float(member.e0.numpy() @ v_star) + member.e0_unknown * member.v_unknown
        ),
    }


def _finish(
    settings: OptimiserSettings, mode: str, guarded: bool, log: Log
) -> tuple[OptimiserSettings, dict[str, Any]]:
    """
    Return the optimiser's settings.

    optimizer.iterations of the exact gradient, or none where averager.finish (``mode``) says
    (auto: none where the input guard is on).
    """
    skip = mode == 'never' or (mode == 'auto' and guarded)
    why = f'averager.finish {mode}' + (
        ' and the input guard is on' if mode == 'auto' and guarded else ''
    )
    if skip:
        settings = replace(settings, iterations=0)
    finish = f'{settings.iterations} exact-gradient iterations'
    if skip:
        finish = 'no exact-gradient finish'
    log(f'averager: {finish} — {why}')
    return settings, {'iterations': settings.iterations, 'why': why}


def dynamics_arrays(dynamics: LocalDynamics) -> dict[str, np.ndarray]:
    """
    Return f̂'s scales as a run keeps them beside its mixture.

    The states' and actions' means and spreads, the reward's mean and spread.
    """
    return {
        'state_mean': dynamics.state_scale.mean.numpy(),
        'state_std': dynamics.state_scale.std.numpy(),
        'action_mean': dynamics.action_scale.mean.numpy(),
        'action_std': dynamics.action_scale.std.numpy(),
        'reward_scale': np.asarray([dynamics.reward_mean, dynamics.reward_std]),
    }


def dynamics_summary(dynamics: LocalDynamics, integral: str) -> dict[str, Any]:
    """
    Return what summary.json says of f̂'s mixture: its k and how its EM ended.

    One model, chosen without BIC; ``integral`` names how the method integrates it.
    """
    return {
        'components': dynamics.k,
        'bic': {},
        'ensemble': 1,
        'integral': integral,
        'mixture_converged': bool(dynamics.gmr.mixture.converged),
        'em_iterations': len(dynamics.gmr.mixture.history),
    }


def _files(
    dynamics: LocalDynamics, state: _Basis, centres_raw: torch.Tensor
) -> dict[str, dict[str, np.ndarray]]:
    """averager.npz: the dynamics mixture, the centres and f̂'s scales."""
    return {
        'averager.npz': {
            **dynamics.gmr.mixture.to_numpy(),
            'centres': state.centres,
            'centres_raw': centres_raw.numpy(),
            **dynamics_arrays(dynamics),
        }
    }


def build_averager_problem(
    setup: ReadsProblemSections, data: Transitions, seed: int, log: Log = no_log
) -> Problem:
    """
    Averager POEM (docs/method.md §11).

    f̂ by local linear experts, a k-means centre basis with the unknown state, H steps a backup;
    the actor starts from value iteration at the centres distilled by regression.
    """
    system = make_system(setup)
    check_dims(system, data)
    sm = system.state_map(setup.mixture.representation)
    s0 = initial_states(system, data, seed)
    t0 = time.perf_counter()
    dynamics, k_choice = averager_dynamics(system, setup, data, seed, log)
    with torch.no_grad():
        z = dynamics.z(torch.as_tensor(data.states)).numpy()
    av = setup.averager
    state = _state_basis(av, z, seed, log)
    box = action_box(data, system.action_low, system.action_high)
    steps, steps_choice = _backup_steps(av, dynamics, data.states, state.spacing, box, log)
    inputs, guard_choice = _input_guard(av, system, data, dynamics, z, state.basis.k, box, seed,
                                        log)
    centres_raw = dynamics.raw(torch.as_tensor(state.centres))
    v_unknown = float(data.rewards.min()) / (1.0 - setup.gamma)
    member = AveragerObjective(
        dynamics,
        state.basis,
        centres_raw,
        torch.as_tensor(s0),
        setup.gamma,
        steps,
        v_unknown,
        inputs,
    )
    actor, spec, scale = make_actor(system, setup.policy, setup.behavior.gain, sm, data,
                                    Seeds(seed).actor())
    init = _initialise(av, member, actor, data, z, box, seed, log)
    fit_seconds = time.perf_counter() - t0
    settings, finish_choice = _finish(
        optimiser_settings(setup.optimizer, setup.guard, setup.gamma, data, seed), av.finish,
        inputs is not None, log)
    chosen = {
        'k_g': k_choice,
        **state.chosen,
        'H': steps_choice,
        'v_unknown': v_unknown,
        'input_guard': guard_choice,
        'initialisation': init,
        'finish': finish_choice,
    }
    summary = {**dynamics_summary(dynamics, f'averager (H {steps})'), 'averager': chosen,
               'j_hat_is': J_HAT_PESSIMISTIC}
    return Problem(setup=setup, system=system, initial_states=s0,
                   objective=EnsembleObjective([member]), holdout=None, actor=actor, spec=spec,
                   state_map=sm, input_scale=scale, settings=settings, fit_seconds=fit_seconds,
                   model_files=_files(dynamics, state, centres_raw), model_size=dynamics.k,
                   model_size_unit='components', model_summary=summary,
                   data_used=whole_data_use(setup.method, data, s0, state.basis.k))
