"""
Speed and accuracy of the transition integrals (`poem bench`), and the mixture fit's speed.

For each rule: seconds per optimisation iteration (Ĵ and ∇Ĵ), the relative error of P (Frobenius)
and the angle of ∇θĴ, both against a large Monte-Carlo reference integral, at a few fixed seeded
policies. The model and µ0 are those of the objective `poem fit` ascends (its first mixture,
:func:`~poem_ros.learn.estimators.build_objective`); the data come from the config's own generator.
"""

from __future__ import annotations

import time
from typing import Any, TYPE_CHECKING

import numpy as np
from poem_ros.core.dataset import Transitions
from poem_ros.core.mixture import EMSettings, fit_mixture
from poem_ros.core.model import build_columns
from poem_ros.core.poem import Objective
from poem_ros.core.representation import Standardizer
from poem_ros.core.transition import BlockIntegral
from poem_ros.envs.data_size import check_generated
from poem_ros.envs.generators import generate
from poem_ros.envs.systems import make_system
from poem_ros.errors import UsageError
from poem_ros.learn.estimators import build_objective
from poem_ros.learn.objective import make_actor
from poem_ros.learn.seeds import Seeds
from poem_ros.report.gradcheck import angle_deg
import torch

if TYPE_CHECKING:
    from poem_ros.envs.base import System
    from poem_ros.learn.sections import ReadsModelSections, ReadsProblemSections
    from poem_ros.settings import Setup

__all__ = ['bench_integrals', 'bench_mixture', 'integral_figures', 'BENCH_RULES']

BENCH_RULES = (
    'mc',
    'crn',
    'gauss-hermite-3',
    'gauss-hermite-5',
    'unscented',
    'sobol-64',
    'sobol-128',
    'rqmc-64',
    'rqmc-128',
)


def _gradient(obj: Objective, actor: torch.nn.Module) -> tuple[np.ndarray, float]:
    """∇Ĵ as one vector, and the seconds it took."""
    actor.zero_grad()
    t0 = time.perf_counter()
    obj.backward(actor)
    dt = time.perf_counter() - t0
    return torch.cat([p.grad.reshape(-1) for p in actor.parameters()]).numpy().copy(), dt


def bench_integrals(cfg: ReadsProblemSections, data: Transitions, seed: int, policies: int = 3,
                    reference_samples: int = 20000, repeats: int = 3,
                    rules: tuple[str, ...] = BENCH_RULES) -> dict[str, Any]:
    """Per rule: seconds per iteration, P relative error and gradient angle vs the reference."""
    problem = build_objective(cfg, data, seed)
    if not problem.models:
        raise UsageError(
            f"poem bench measures the mixture's transition integrals; method {cfg.method!r} has"
            ' none'
        )
    model, sm, seeds = problem.models[0], problem.state_map, Seeds(seed)
    s0 = torch.as_tensor(problem.initial_states)
    system = problem.system
    actors = [make_actor(system, cfg.policy, cfg.behavior.gain, sm, data, seeds.actor(i))[0]
              for i in range(policies)]
    ref = BlockIntegral('crn', model, reference_samples, seeds.reference_integral())
    ref_obj = Objective(model, ref, s0, cfg.gamma)
    ref_p, ref_g = [], []
    for actor in actors:
        with torch.no_grad():
            ref_p.append(ref.p_matrix(actor))
        ref_g.append(_gradient(ref_obj, actor)[0])
    out: dict[str, Any] = {}
    for rule in rules:
        integral = BlockIntegral(rule, model, cfg.transition.samples, seed)
        obj = Objective(model, integral, s0, cfg.gamma)
        times, errs, angles = [], [], []
        for actor, p_ref, g_ref in zip(actors, ref_p, ref_g):
            with torch.no_grad():
                p = integral.p_matrix(actor)
            errs.append(float(torch.linalg.norm(p - p_ref) / torch.linalg.norm(p_ref)))
            g, _ = _gradient(obj, actor)
            angles.append(angle_deg(g, g_ref))
            times += [_gradient(obj, actor)[1] for _ in range(repeats)]
        out[rule] = {
            'seconds_per_iteration': float(np.median(times)),
            'P_relative_error': float(np.mean(errs)),
            'grad_angle_deg': float(np.mean(angles)),
            'nodes_per_component': int(integral.nodes()[1].numel()),
        }
    return {'integrals': out, 'reference': {'rule': 'crn', 'samples': reference_samples},
            'components': model.k, 'policies': policies}


def bench_mixture(system: System, cfg: ReadsModelSections, data: Transitions, k: int, seed: int
                  ) -> dict[str, Any]:
    """
    Seconds to fit a k-component block mixture to the data.

    Columns built as `poem fit` does.
    """
    settings = cfg.mixture
    joint, layout = build_columns(
        data,
        system.state_map(settings.representation),
        cfg.gamma,
        settings,
        system.action_low,
        system.action_high,
        np.random.default_rng(seed),
        cfg.qvalue,
    )
    z = Standardizer.fit(torch.as_tensor(joint))(torch.as_tensor(joint)).numpy()
    t0 = time.perf_counter()
    m = fit_mixture(
        z,
        k,
        EMSettings(
            block_split=layout.block_split,
            ridge=settings.ridge,
            tol=settings.tol,
            max_iter=settings.max_iter,
            seed=seed,
        ),
    )
    return {'samples': len(data), 'components': k, 'seconds': time.perf_counter() - t0,
            'em_iterations': len(m.history), 'converged': m.converged}


def integral_figures(cfg: Setup, seed: int, quick: bool, policies: int, reference_samples: int,
                     components: int) -> dict[str, Any]:
    """
    Return `poem bench`'s figures: the integrals on the config's own data, and the mixture fit.

    The integrals are those of POEM's mixture whatever method the file fits with. ``quick``: a
    10 x 10 x 3 grid (or 40 episodes of 10 steps), k 8, one policy, a small reference.
    """
    if cfg.method not in ('poem', 'semi'):
        cfg = cfg.override({'method': 'poem'})
    system = make_system(cfg)
    grid = system.grid_data
    if quick:
        size = {'grid': (10, 10, 3)} if grid else {'episodes': 40, 'steps': 10}
    else:
        size = {'grid': tuple(cfg.data.grid)} if grid else {}
    check_generated(cfg, size.get('grid'), size.get('episodes'), size.get('steps'))
    data = generate(cfg, seed=seed, **size)
    if quick:
        cfg = cfg.override({'mixture': {'components': [8]}, 'transition': {'samples': 200}})
        out = bench_integrals(cfg, data, seed, policies=1, reference_samples=2000, repeats=1)
        out['mixture'] = bench_mixture(system, cfg, data, 8, seed)
        return out
    out = bench_integrals(cfg, data, seed, policies=policies, reference_samples=reference_samples)
    mix_data = data if grid else generate(cfg, episodes=2000, steps=20, seed=seed)
    out['mixture'] = bench_mixture(system, cfg, mix_data, components, seed)
    return out
