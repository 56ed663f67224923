"""
The rollout method's :class:`~poem_ros.learn.objective.Problem`: robots with many joints.

f̂ by the mixture's local linear experts (k_g by held-out one-step error, one global linear model
among the candidates), r̂ a quadratic fitted to the logged rewards, the trust region's floor a low
quantile of the logged inputs' own log-density, T the median logged episode length. The actor
starts from a discounted LQR on the learned model (a linear actor takes its gain, an MLP is
distilled from it on the logged states) and the one optimiser finishes it with the exact gradient
through the rollout. Every choice is logged in one line and kept in summary.json.
"""

from __future__ import annotations

import copy
from dataclasses import replace
import sys
import time
from typing import Any, TYPE_CHECKING

import numpy as np
from poem_ros.core.averager import distil
from poem_ros.core.critic import CriticSettings, TdCritic, ValueCritic
from poem_ros.core.dataset import Transitions
from poem_ros.core.ensemble import (calibrate_penalty, EnsembleDynamics, held_out_errors,
                                    HeldOutErrors)
from poem_ros.core.local_dynamics import fit_local_dynamics, Kinematics, LocalDynamics
from poem_ros.core.mlp_dynamics import fit_mlp_dynamics, MLPDynamics, MLPSettings
from poem_ros.core.poem import EnsembleObjective
from poem_ros.core.rollout import (fit_quadratic_reward, LqrStart, model_inputs, model_lqr,
                                   QuadraticReward, RolloutObjective)
from poem_ros.envs.base import System
from poem_ros.envs.systems import make_system
from poem_ros.errors import DataError
from poem_ros.learn.averager import (choice_split, choose_dynamics, dynamics_arrays,
                                     dynamics_summary, em_settings)
from poem_ros.learn.objective import (bootstrap_episodes, check_dims, initial_states, Log,
                                      make_actor, no_log, optimiser_settings, Problem,
                                      whole_data_use)
from poem_ros.learn.seeds import Seeds
import torch
from torch import nn

if TYPE_CHECKING:
    from poem_ros.core.settings import MixtureSettings
    from poem_ros.learn.sections import ReadsProblemSections
    from poem_ros.learn.settings import AveragerSettings, RolloutSettings

__all__ = ['build_rollout_problem', 'J_HAT_GUARDED']

J_HAT_GUARDED = (
    'a pessimistic score, not a value: every model step outside the data pays a penalty that '
    'grows with its distance from the logged (s, a)'
)
"""What the rollout method's Ĵ is, wherever it is shown."""

J_HAT_CRITIC = (
    "; past the horizon it is V's opinion: a value learned on the model's own rollouts"
    ' (rollout.critic td)'
)
"""What Ĵ is besides, where it ends in a learned value."""


def _critic(ro: RolloutSettings, dynamics: LocalDynamics, data: Transitions, gamma: float,
            seed: int) -> TdCritic | None:
    """Return V beyond the horizon (rollout.critic td), its values in the rewards' units."""
    if ro.critic == 'off':
        return None
    settings = CriticSettings(hidden=tuple(ro.critic_hidden), lr=ro.critic_lr,
                              steps=ro.critic_steps, lam=ro.critic_lambda,
                              warmup=ro.critic_warmup, seed=Seeds(seed).critic(),
                              ceiling=float(data.rewards.max()) / (1.0 - gamma))
    with torch.no_grad():
        dim = dynamics.z(torch.as_tensor(data.states[:1])).shape[1]
    scale = float(np.std(data.rewards)) / (1.0 - gamma) or 1.0
    return TdCritic(ValueCritic(dynamics.z, dim, settings.hidden, scale, settings.seed), gamma,
                    settings)


def _warm_critic(ro: RolloutSettings, member: RolloutObjective, actor: nn.Module,
                 log: Log) -> dict[str, Any]:
    """Fit V to the starting actor's rollouts; what summary.json keeps of the critic."""
    if member.critic is None:
        log('rollout: no value beyond T — rollout.critic off')
        return {'kind': 'off'}
    before = member.evaluate(actor)
    loss = member.warm_up(actor)
    after = member.evaluate(actor)
    log(f'rollout: value beyond T by TD(λ {ro.critic_lambda:g}) on the rollouts, MLP'
        f' {list(ro.critic_hidden)}; {ro.critic_warmup} warm-up steps on the starting actor'
        f' (loss {loss:.3g}, Ĵ {before:.4g} → {after:.4g}), then {ro.critic_steps} after each'
        " of the actor's — rollout.critic td")
    return {'kind': 'td', 'lambda': ro.critic_lambda, 'hidden': list(ro.critic_hidden),
            'warmup_steps': ro.critic_warmup, 'steps_per_actor_step': ro.critic_steps,
            'warmup_loss': loss, 'j_hat_before_warmup': before}


def _horizon(ro: RolloutSettings, data: Transitions) -> tuple[int, str]:
    """T by its rule (or rollout.horizon)."""
    if ro.horizon != 'auto':
        return int(ro.horizon), 'rollout.horizon'
    lengths = np.unique(data.episodes, return_counts=True)[1]
    median = int(np.median(lengths))
    return min(max(median, 1), ro.max_horizon), (
        f'median logged episode length {median}, at most rollout.max_horizon {ro.max_horizon}'
    )


def _kinematics(ro: RolloutSettings, system: System) -> tuple[Kinematics | None, str]:
    """Return the kinematics where the state is (q, q̇) and rollout.kinematics allows, and why."""
    fields, dt = tuple(system.state_fields), system.sections.system.dt
    if ro.kinematics == 'off':
        return None, 'off — rollout.kinematics off'
    if fields[:2] != ('position', 'velocity'):
        return None, f'off — the state is {list(fields)}, not positions then velocities'
    n = len(system.joints)
    return Kinematics(tuple(range(n)), tuple(range(n, 2 * n)), float(dt)), (
        f'on — positions move by the trapezoid of the velocities over dt {dt:g}'
    )


def _support(
    ro: RolloutSettings, dynamics: LocalDynamics, data: Transitions
) -> tuple[float, dict[str, Any]]:
    """Return the trust region's floor: rollout.support_quantile of the inputs' log-density."""
    with torch.no_grad():
        logp = dynamics.gmr.log_marginal(
            model_inputs(dynamics, torch.as_tensor(data.states), torch.as_tensor(data.actions))
        ).numpy()
    floor = float(np.quantile(logp, ro.support_quantile))
    return floor, {
        'floor': floor,
        'width': ro.support_width,
        'why': f"{ro.support_quantile:g} quantile of the {len(logp)} logged inputs' log-density"
               f' (median {float(np.median(logp)):.4g})',
    }


def _starting_actor(
    ro: RolloutSettings,
    av: AveragerSettings,
    system: System,
    actor: nn.Module,
    objective: RolloutObjective,
    data: Transitions,
    seed: int,
    log: Log,
    candidates: list[tuple[str, dict[str, torch.Tensor]]],
) -> dict[str, Any]:
    """
    Put the model's LQR into the actor (rollout.start lqr); what it was.

    One LQR per rest state searched from each of the rollout.lqr_starts best logged transitions
    (their positions at zero velocity, where the state has kinematics); the one of highest Ĵ is
    kept. Every LQR tried goes into ``candidates`` (label, weights).
    """
    if ro.start == 'zero':
        log('rollout: the actor starts as configured — rollout.start zero')
        return {'start': 'zero'}
    rows = np.argsort(-data.rewards, kind='stable')[:ro.lqr_starts]
    tried: list[tuple[float, LqrStart, str, dict[str, torch.Tensor]]] = []
    refused: list[str] = []
    initial = copy.deepcopy(actor.state_dict())
    kin = objective.dynamics.kinematics
    for row in rows:
        start = data.states[row].copy()
        if kin is not None:
            start[list(kin.velocities)] = 0.0
        try:
            lqr = model_lqr(objective, start, data.actions[row])
        except DataError as exc:
            refused.append(str(exc))
            continue
        actor.load_state_dict(initial)
        how = _load_lqr(actor, lqr, data, system, av, seed)
        tried.append((objective.evaluate(actor), lqr, how, copy.deepcopy(actor.state_dict())))
    if not tried:
        actor.load_state_dict(initial)
        log(f'rollout: the actor starts as configured — {refused[0]}')
        return {'start': 'zero', 'why': refused[0]}
    best = max(range(len(tried)), key=lambda i: tried[i][0])
    _, lqr, how, weights = tried[best]
    actor.load_state_dict(weights)
    candidates.extend(
        (f"LQR start {i + 1}{' (the start)' if i == best else ''}", t[3])
        for i, t in enumerate(tried)
    )
    log(f'rollout: the actor starts from an LQR on the learned model at a rest state, the best'
        f" Ĵ of {len(tried)} ({', '.join(f'{t[0]:.4g}' for t in tried)}; model rest residual"
        f' {lqr.residual:.3g}; {how})')
    return {
        'start': 'lqr',
        'how': how,
        'candidates_j_hat': [t[0] for t in tried],
        'peak_state': lqr.state.tolist(),
        'rest_action': lqr.action.tolist(),
        'rest_residual': lqr.residual,
        'gain': (-lqr.gain).reshape(-1).tolist(),
        'offset': lqr.offset.tolist(),
    }


def _load_lqr(actor: nn.Module, lqr: LqrStart, data: Transitions, system: System,
              av: AveragerSettings, seed: int) -> str:
    """
    Set a linear actor to u = −K s + b, or distil that policy into an MLP on logged states.

    Distilled in averager.distil_steps at averager.distil_lr, within the system's limits.
    """
    gain = torch.as_tensor(-lqr.gain)
    offset = torch.as_tensor(lqr.offset)
    if getattr(actor, 'structure', None) == 'full':
        with torch.no_grad():
            actor.gain.copy_(gain)
            if actor.offset is not None:
                actor.offset.copy_(offset)
        if actor.offset is None and np.abs(lqr.offset).max() > 1e-6:
            return 'gain set; its offset dropped (policy.offset false)'
        return 'gain set'
    if getattr(actor, 'structure', None) == 'diagonal':
        return 'kept: a diagonal gain cannot hold the LQR (policy.gain_structure full can)'
    states = torch.as_tensor(data.states)
    targets = states @ gain.T + offset
    targets = torch.maximum(torch.minimum(targets, torch.as_tensor(system.action_high)),
                            torch.as_tensor(system.action_low))
    steps = av.distil_steps
    mse = distil(actor, states, targets, steps, av.distil_lr, Seeds(seed).actor())
    return f'distilled into the MLP in {steps} steps (mse {mse:.4g})'


def subsample_episodes(data: Transitions, limit: int, seed: int) -> tuple[Transitions, str]:
    """
    At most ``limit`` transitions of ``data``: whole episodes in a seeded order (0: all of them).

    Always at least one episode; kept in their logged order.
    """
    if not limit or len(data) <= limit:
        return data, f'all {len(data)} logged transitions'
    ids, counts = np.unique(data.episodes, return_counts=True)
    order = np.random.default_rng(Seeds(seed).subsample()).permutation(ids.size)
    fits = np.cumsum(counts[order]) <= limit
    fits[0] = True
    keep = np.isin(data.episodes, ids[order[fits]])
    kept = data.subset(keep)
    return kept, (f'{len(kept)} of {len(data)} logged transitions ({int(fits.sum())} of'
                  f' {ids.size} episodes, seeded; rollout.max_transitions {limit})')


def _train_member(data: Transitions, base: LocalDynamics, settings: MLPSettings, log: Log,
                  name: str, every: int = 25) -> MLPDynamics:
    """Train one MLP member, its held-out error said every ``every`` epochs and at its end."""
    told: list[tuple[int, float, float]] = []

    def said(epoch: int, error: float, best: float) -> None:
        """Keep the epoch's figures; log them on every ``every``-th epoch."""
        told.append((epoch, error, best))
        if epoch % every == 0:
            log(f'rollout: MLP member {name} epoch {epoch}: held-out mse {error:.4g}'
                f' (best {best:.4g})')
    member = fit_mlp_dynamics(data, base, settings, said)
    epochs, _, best = told[-1]
    log(f'rollout: MLP member {name} trained: {epochs} epoch(s), best held-out mse {best:.4g}'
        + (f' (stopped: no better for {settings.patience} epochs)' if epochs < settings.epochs
           else ''))
    return member


def _members(ro: RolloutSettings, ms: MixtureSettings, data: Transitions, base: LocalDynamics,
             k: int, seed: int, stream: int, kind: str,
             log: Log = no_log) -> list[LocalDynamics | MLPDynamics]:
    """
    Return B members, each fitted on its own bootstrap of the logged episodes.

    ``kind`` mixture: k components of local linear experts; mlp: a probabilistic MLP in
    ``base``'s coordinates. Member b of stream s draws the same episodes whatever its kind.
    """
    seeds = Seeds(seed)
    low, high = base.action_low.numpy(), base.action_high.numpy()
    members: list[LocalDynamics | MLPDynamics] = []
    if kind == 'mlp':
        log(f'rollout: training {ro.ensemble} probabilistic MLP member(s) on bootstraps of'
            f' {len(data)} transitions (at most {ro.mlp_epochs} epochs each)')
    for b in range(ro.ensemble):
        index = stream + b + 1
        sample = bootstrap_episodes(data, seeds.bootstrap(index))
        if kind == 'mlp':
            members.append(_train_member(sample, base, MLPSettings(
                hidden=tuple(ro.mlp_hidden), epochs=ro.mlp_epochs, seed=seeds.network(index)),
                log, f'{b + 1}/{ro.ensemble}'))
            continue
        em = em_settings(ms, seeds.mixture(index))
        member = fit_local_dynamics(sample, base.state_map, k, low, high, em)
        member.kinematics = base.kinematics
        members.append(member)
    return members


def _errors_summary(errors: HeldOutErrors) -> dict[str, float]:
    """Return what summary.json keeps of held-out errors."""
    return {'one_step': errors.one_step, 'h_step': errors.h_step,
            'return_error_median': float(np.median(errors.return_error)),
            'spread_median': float(np.median(errors.spread))}


def _ensemble(
    ro: RolloutSettings, ms: MixtureSettings, data: Transitions, base: LocalDynamics,
    reward: QuadraticReward, k: int, single: LocalDynamics | None, seed: int, log: Log
) -> tuple[LocalDynamics | EnsembleDynamics, float, dict[str, Any]]:
    """
    Return the rollouts' model, the weight of its penalty and what held-out data measured.

    One mixture of the training episodes is judged on the held-out ones (one-step and H-step
    error, open loop under the logged actions). With rollout.ensemble B > 1 or MLP members, B
    bootstrap members of the training episodes are judged there too (their mean's errors, the
    penalty's λ from the H-step return errors; rollout.ensemble_model auto: mixtures and MLPs
    both, the lower H-step error kept), then B members of that kind on bootstraps of every
    episode are the model. ``single`` is the mixture of the training episodes where choosing
    k_g fitted it.
    """
    train, held = choice_split(data, ro.holdout_fraction, seed)
    if single is None:
        single = fit_local_dynamics(train, base.state_map, k, base.action_low.numpy(),
                                    base.action_high.numpy(),
                                    em_settings(ms, Seeds(seed).mixture()))
    single.kinematics = base.kinematics
    one = held_out_errors(EnsembleDynamics(base, [single]), reward, held, ro.error_steps, seed)
    one_model = {'one_step': one.one_step, 'h_step': one.h_step,
                 'return_error_median': float(np.median(one.return_error))}
    if ro.ensemble == 1 and ro.ensemble_model == 'mixture':
        log(f'rollout: held-out error ({len(held)} transitions) of one model: one-step'
            f' {one.one_step:.4g}, {one.steps}-step {one.h_step:.4g}, median |{one.steps}-step'
            f" return error| {one_model['return_error_median']:.4g}; no ensemble penalty —"
            ' rollout.ensemble 1')
        return base, 0.0, {'members': 1, 'heldout': {'transitions': len(held), 'H': one.steps,
                                                     'one_model': one_model}}
    kinds = ('mixture', 'mlp') if ro.ensemble_model == 'auto' else (ro.ensemble_model,)
    trials = {
        kind: held_out_errors(EnsembleDynamics(base, _members(ro, ms, train, base, k, seed, 0,
                                                              kind, log)),
                              reward, held, ro.error_steps, seed)
        for kind in kinds
    }
    kind = min(kinds, key=lambda x: trials[x].h_step)
    for name, errors in trials.items():
        log(f'rollout: held-out error of {ro.ensemble} {name} member(s) (their mean): one-step'
            f' {errors.one_step:.4g}, {errors.steps}-step {errors.h_step:.4g}, median'
            f' |{errors.steps}-step return error| {float(np.median(errors.return_error)):.4g}'
            + (' — kept' if name == kind and len(kinds) > 1 else ''))
    many = trials[kind]
    ratio, witness = calibrate_penalty(many)
    if ro.uncertainty == 'auto':
        weight = ratio
        why = (f'median |{many.steps}-step return error| / median Σ u over {many.spread.size}'
               f' held-out windows (their rank correlation {witness:.3g}; 0 where not positive)')
    else:
        weight, why = float(ro.uncertainty), 'rollout.uncertainty'
    log(f'rollout: held-out error ({len(held)} transitions), one model: one-step'
        f' {one.one_step:.4g}, {one.steps}-step {one.h_step:.4g}; mean of {ro.ensemble}: one-step'
        f' {many.one_step:.4g}, {many.steps}-step {many.h_step:.4g}; median Σ u'
        f' {float(np.median(many.spread)):.4g}')
    what = f'mixtures (k {k})' if kind == 'mixture' else 'probabilistic MLPs'
    log(f'rollout: ensemble of {ro.ensemble} bootstrap {what}, penalty λ {weight:.4g}'
        f' · u per step — {why}')
    model = EnsembleDynamics(base, _members(ro, ms, data, base, k, seed, ro.ensemble, kind,
                                            log))
    return model, weight, {
        'members': ro.ensemble,
        'model': kind,
        'uncertainty': {'value': weight, 'why': why, 'spread_error_spearman': witness},
        'heldout': {
            'transitions': len(held),
            'H': many.steps,
            'one_model': one_model,
            'ensemble_mean': _errors_summary(many),
            **{f'ensemble_mean_{name}': _errors_summary(e) for name, e in trials.items()},
        },
    }


def build_rollout_problem(
    setup: ReadsProblemSections, data: Transitions, seed: int, log: Log = no_log
) -> Problem:
    """Policy search through guarded rollouts of the mixture's local linear dynamics."""
    system = make_system(setup)
    check_dims(system, data)
    ro = setup.rollout
    data, used = subsample_episodes(data, ro.max_transitions, seed)
    log(f'rollout: fitted to {used}')
    sm = system.state_map(setup.mixture.representation)
    s0 = initial_states(system, data, seed) if ro.start_states == 'episodes' else data.states
    if len(s0) > ro.starts:
        rows = np.random.default_rng(Seeds(seed).initial_states()).choice(
            len(s0), ro.starts, replace=False
        )
        s0 = s0[np.sort(rows)]
    t0 = time.perf_counter()
    trained: dict[int, LocalDynamics] = {}
    dynamics, k_choice = choose_dynamics(
        system, sm, setup.mixture, data, seed, ro.components, ro.holdout_fraction, 'rollout', log,
        trained
    )
    dynamics.kinematics, kin_why = _kinematics(ro, system)
    log(f'rollout: kinematics {kin_why}')
    reward, r2 = fit_quadratic_reward(dynamics, data, ro.reward_ridge, ro.reward_focus)
    log(f'rollout: r̂ quadratic in (z(φ(s)), z(a), z(φ(s′))), R² {r2:.6f} on the logged rewards')
    horizon, horizon_why = _horizon(ro, data)
    log(f'rollout: T {horizon} — {horizon_why}')
    floor, support = _support(ro, dynamics, data)
    log(f"rollout: trust region below log p {floor:.4g} — {support['why']}")
    penalty = float(data.rewards.max() - data.rewards.min())
    model, weight, ensemble = _ensemble(ro, setup.mixture, data, dynamics, reward,
                                        k_choice['value'], trained.get(k_choice['value']), seed,
                                        log)
    member = RolloutObjective(model, reward, torch.as_tensor(s0), setup.gamma, horizon,
                              floor, ro.support_width, penalty, weight,
                              _critic(ro, dynamics, data, setup.gamma, seed))
    actor, spec, scale = make_actor(system, setup.policy, setup.behavior.gain, sm, data,
                                    Seeds(seed).actor())
    candidates: list[tuple[str, dict[str, torch.Tensor]]] = []
    start = _starting_actor(ro, setup.averager, system, actor, member, data, seed, log,
                            candidates)
    critic = _warm_critic(ro, member, actor, log)
    fit_seconds = time.perf_counter() - t0
    settings = replace(optimiser_settings(setup.optimizer, setup.guard, setup.gamma, data, seed),
                       j_bounds=(-sys.float_info.max, sys.float_info.max))
    chosen = {
        'transitions': used,
        'k_g': k_choice,
        'kinematics': kin_why,
        'reward_r2': r2,
        'T': {'value': horizon, 'why': horizon_why},
        'support': support,
        'penalty': penalty,
        'ensemble': ensemble,
        'initialisation': start,
        'critic': critic,
        'start_j_hat': member.evaluate(actor),
    }
    summary = {**dynamics_summary(dynamics, f'rollout (T {horizon})'), 'rollout': chosen,
               'ensemble': len(model.members) if isinstance(model, EnsembleDynamics) else 1,
               'j_hat_is': J_HAT_GUARDED + (J_HAT_CRITIC if ro.critic == 'td' else '')}
    files = {'rollout.npz': {**dynamics.gmr.mixture.to_numpy(), **dynamics_arrays(dynamics),
                             'reward_coef': reward.coef.numpy(),
                             'support_floor': np.asarray([floor])}}
    return Problem(setup=setup, system=system, initial_states=s0,
                   objective=EnsembleObjective([member]), holdout=None, actor=actor, spec=spec,
                   state_map=sm, input_scale=scale, settings=settings, fit_seconds=fit_seconds,
                   model_files=files, model_size=dynamics.k, model_size_unit='components',
                   model_summary=summary, data_used=whole_data_use(setup.method, data, s0, 0),
                   candidates=candidates)
