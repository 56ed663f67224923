"""Ground-truth evaluation of a run's deployable actor (`poem evaluate`).

The exported ``actor.pt2`` is what gets judged, loaded as the policy server would load it.
Pendulum: undiscounted return from hanging down over 500 steps, and the mean over 20 gymnasium
episodes of 200 steps (seeds 0–19). LQR: the closed-form J of the learned gain (or Monte-Carlo
rollouts for a nonlinear actor) beside the model's Ĵ.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import torch

from poem_ros.core.policies import load_exported
from poem_ros.envs.lqr import InitialStates, LQRParams, UnstableGainError, expected_return, lqr_step, optimal_gain
from poem_ros.envs.pendulum import PendulumParams, Policy, gym_mean_return, hanging_down_return

__all__ = ['RunNotFoundError', 'load_actor', 'numpy_policy', 'evaluate_run', 'evaluate_policy', 'lqr_initial_states',
           'lqr_rollout_values', 'linear_gain_of']


class RunNotFoundError(FileNotFoundError):
    """The path is not a finished run directory."""


def load_actor(run: Path) -> torch.nn.Module:
    """The exported actor of a finished run."""
    run = Path(run)
    if not (run / 'actor.pt2').is_file() or not (run / 'summary.json').is_file():
        raise RunNotFoundError(f'{run} is not a finished run directory (no actor.pt2/summary.json)')
    return load_exported(run / 'actor.pt2')


def numpy_policy(module: torch.nn.Module) -> Policy:
    """Wrap an actor module as a numpy (n, ds) → (n, da) policy."""
    def policy(states: np.ndarray) -> np.ndarray:
        with torch.no_grad():
            return module(torch.as_tensor(np.asarray(states, dtype=np.float64))).numpy()
    return policy


def lqr_initial_states(cfg: dict[str, Any]) -> InitialStates:
    """µ0 of the LQR evaluation; 'data' starts fall back to the configured box."""
    init = cfg['initial_state']
    if init['kind'] == 'data':
        return InitialStates('uniform', low=np.asarray(cfg['data']['initial_low']),
                             high=np.asarray(cfg['data']['initial_high']))
    return InitialStates.from_config(cfg)


def linear_gain_of(policy: Policy, state_dim: int) -> np.ndarray | None:
    """K if the policy is exactly linear (checked on random states), else None."""
    rng = np.random.default_rng(0)
    x = rng.normal(size=(16, state_dim))
    k = policy(np.eye(state_dim)).T
    return k if np.allclose(policy(x), x @ k.T, rtol=1e-9, atol=1e-12) else None


def lqr_rollout_values(params: LQRParams, policy: Policy, states: np.ndarray, gamma: float) -> np.ndarray:
    """Discounted return from each state under any policy, to the step where γ^T < 1e-10; all −inf once a
    state diverges."""
    x = np.asarray(states, dtype=np.float64)
    total, disc = np.zeros(len(x)), 1.0
    steps = int(np.ceil(np.log(1e-10) / np.log(max(gamma, 1e-3)))) if gamma > 0 else 1
    for _ in range(steps):
        x, r = lqr_step(params, x, policy(x))
        total += disc * r
        disc *= gamma
        if not np.all(np.isfinite(x)):
            return np.full(len(total), float('-inf'))
    return total


def _lqr_rollout_return(params: LQRParams, policy: Policy, gamma: float, init: InitialStates) -> float:
    """Monte-Carlo discounted return of any policy over 4000 draws of µ0."""
    return float(lqr_rollout_values(params, policy, init.sample(np.random.default_rng(0), 4000), gamma).mean())


def evaluate_policy(cfg: dict[str, Any], policy: Policy) -> dict[str, Any]:
    """The ground-truth figures of a policy for the configured system."""
    ev = cfg['evaluate']
    if cfg['system']['name'] == 'pendulum':
        params = PendulumParams.from_config(cfg)
        return {f'hanging_down_{ev["steps"]}': hanging_down_return(params, policy, ev['steps']),
                f'gym_mean_{ev["gym_steps"]}': gym_mean_return(policy, ev['gym_episodes'], ev['gym_steps'], params)}
    params = LQRParams.from_config(cfg)
    init = lqr_initial_states(cfg)
    gamma = cfg['gamma']
    k_opt, _ = optimal_gain(params, gamma)
    j_star = expected_return(params, k_opt, gamma, init)
    gain = linear_gain_of(policy, params.state_dim)
    out: dict[str, Any] = {'J_star': j_star}
    if gain is not None:
        out['gain'] = gain.reshape(-1).tolist()
        try:
            out['J_true'] = expected_return(params, gain, gamma, init)
            out['stable'] = True
        except UnstableGainError:
            out['J_true'] = float('-inf')
            out['stable'] = False
    else:
        out['J_true'] = _lqr_rollout_return(params, policy, gamma, init)
        out['stable'] = bool(np.isfinite(out['J_true']))
    out['relative_gap'] = (j_star - out['J_true']) / abs(j_star) if np.isfinite(out['J_true']) else float('inf')
    return out


def evaluate_run(run: Path, cfg: dict[str, Any]) -> dict[str, Any]:
    """Evaluate a finished run's exported actor; LQR adds the model's own Ĵ."""
    policy = numpy_policy(load_actor(run))
    out = evaluate_policy(cfg, policy)
    summary = json.loads((Path(run) / 'summary.json').read_text())
    if cfg['system']['name'] == 'lqr':
        out['J_hat'] = summary.get('j_hat')
    else:
        out['j_hat'] = summary.get('j_hat')
    return out
