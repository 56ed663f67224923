"""
Averager POEM's objective.

The held-v/µ surrogate's gradient is ∇Ĵ, the basis is a sub-stochastic averager, and the
data-derived rules and value iteration do what they say.
"""

from __future__ import annotations

import numpy as np
from poem_ros.core.averager import (action_reach, action_variety, AveragerObjective,
                                    candidate_actions, CentreBasis, choose_steps, choose_tau,
                                    fit_centres, value_iteration)
from poem_ros.core.local_dynamics import fit_local_dynamics
from poem_ros.core.mixture import EMSettings
from poem_ros.envs.generators import generate
from poem_ros.envs.systems import make_system
from poem_ros.learn.objective import make_actor, state_map_of
from poem_ros.settings import load_setup
import pytest
import torch


def _problem(policy: str = 'mlp', steps: int = 2, tau: float = 3.0, guard: bool = False):
    """
    Return an averager objective on 1200 random pendulum steps and a fresh actor.

    k_g 6, 60 centres; with ``guard`` 60 input centres too.
    """
    cfg = load_setup(
        None,
        overrides={
            'policy': {
                'kind': policy,
                'hidden': [8],
                'gain_structure': 'full',
                'init_gain': [0.5, -0.3],
            }
        },
    )
    data = generate(cfg, episodes=12, steps=100, behavior='random', seed=0)
    system, sm = make_system(cfg), state_map_of(cfg)
    dyn = fit_local_dynamics(
        data, sm, 6, system.action_low, system.action_high, EMSettings(seed=0, tol=1e-4)
    )
    z = dyn.z(torch.as_tensor(data.states)).numpy()
    centres, h, _ = fit_centres(z, 60, 0, 0.5)
    basis = CentreBasis(torch.as_tensor(centres), h, 8, tau)
    s0 = torch.tensor([[np.pi, 0.0], [2.5, 0.5]], dtype=torch.float64)
    inputs = None
    if guard:
        x = torch.cat(
            [torch.as_tensor(z), dyn.action_scale(torch.as_tensor(data.actions))], dim=1
        ).numpy()
        x_centres, x_h, _ = fit_centres(x, 60, 1, 0.5)
        inputs = CentreBasis(torch.as_tensor(x_centres), x_h, 8, tau)
    obj = AveragerObjective(dyn, basis, dyn.raw(torch.as_tensor(centres)), s0, 0.95, steps,
                            float(data.rewards.min()) / 0.05, inputs)
    return obj, make_actor(system, cfg.policy, cfg.behavior.gain, sm, data, 0)[0], data, cfg


def _autograd_j(obj: AveragerObjective, actor) -> torch.Tensor:
    """Ĵ with autograd through a dense solve: the reference of the surrogate's gradient."""
    r, idx, w, _ = obj.backup(actor)
    lam = torch.eye(obj.basis.k, dtype=torch.float64) - obj.discount * obj.basis.matrix(idx, w)
    return obj.e0 @ torch.linalg.solve(lam, r) + obj.e0_unknown * obj.v_unknown


def _grad(actor) -> torch.Tensor:
    return torch.cat([p.grad.reshape(-1) for p in actor.parameters()])


@pytest.mark.parametrize('steps, guard', [(1, False), (3, False), (3, True)])
def test_surrogate_gradient_equals_autograd_through_the_solve(steps, guard):
    obj, actor, _, _ = _problem(steps=steps, guard=guard)
    actor.zero_grad()
    j = obj.backward(actor)
    surrogate = _grad(actor).clone()
    actor.zero_grad()
    j_ref = _autograd_j(obj, actor)
    j_ref.backward()
    reference = _grad(actor)
    assert j == pytest.approx(float(j_ref.detach()), rel=1e-10)
    assert float(reference.norm()) > 1e-6
    assert torch.allclose(
        surrogate, reference, rtol=1e-6, atol=1e-9 * float(reference.abs().max())
    )


@pytest.mark.parametrize('guard', [False, True])
def test_gradient_equals_finite_differences(guard):
    obj, actor, _, _ = _problem(policy='linear', guard=guard)
    actor.zero_grad()
    obj.backward(actor)
    grad = _grad(actor).clone()
    params = list(actor.parameters())
    fd = []
    eps = 1e-6
    for p in params:
        flat = p.data.view(-1)
        for i in range(flat.numel()):
            flat[i] += eps
            up = obj.evaluate(actor)
            flat[i] -= 2 * eps
            down = obj.evaluate(actor)
            flat[i] += eps
            fd.append((up - down) / (2 * eps))
    assert torch.allclose(grad, torch.tensor(fd, dtype=torch.float64), rtol=1e-4, atol=1e-6)


def test_basis_weights_are_a_sub_stochastic_average_with_the_unknown_state():
    obj, _, data, _ = _problem()
    z = obj.dynamics.z(torch.as_tensor(data.states[:50]))
    idx, w, wu = obj.basis.weights(z)
    assert torch.allclose(w.sum(1) + wu, torch.ones(50, dtype=torch.float64))
    assert bool((w >= 0).all()) and bool((wu > 0).all())
    far = obj.basis.weights(z + 50.0)[2]
    assert bool((far > 0.999).all())
    with torch.no_grad():
        p = obj.basis.matrix(*obj.basis.weights(z)[:2])
    assert float(p.sum(1).max()) < 1.0


def test_values_lie_between_the_unknown_state_and_the_best_reward():
    obj, actor, data, _ = _problem()
    v = obj.values(actor, torch.as_tensor(data.states[:100]))
    assert float(v.min()) >= obj.v_unknown - 1e-9
    assert float(v.max()) <= float(data.rewards.max()) / (1 - obj.gamma) + 1e-9


def test_tau_rule_gives_the_median_logged_state_the_chosen_leak():
    obj, _, data, _ = _problem()
    z = obj.dynamics.z(torch.as_tensor(data.states)).numpy()
    obj.basis.tau = choose_tau(z, obj.basis, 0.01)
    wu = obj.basis.weights(torch.as_tensor(z))[2].numpy()
    assert float(np.median(wu)) == pytest.approx(0.01, rel=1e-6)


def test_steps_rule():
    assert choose_steps(0.3, 0.1, 8) == 3
    assert choose_steps(0.3, 0.1, 8, 2.0) == 6
    assert choose_steps(0.1, 0.3, 8) == 1
    assert choose_steps(1.0, 0.01, 8) == 8
    assert choose_steps(1.0, 0.0, 5) == 5


def test_action_reach_follows_the_model_torque_effect():
    obj, _, data, _ = _problem()
    reach = action_reach(obj.dynamics, data.states, np.array([-2.0]), np.array([2.0]))
    half = action_reach(obj.dynamics, data.states, np.array([-1.0]), np.array([1.0]))
    assert reach > 0 and half == pytest.approx(reach / 2, rel=0.15)


def test_candidate_actions_span_the_box():
    obj, _, data, _ = _problem()
    z = obj.dynamics.z(torch.as_tensor(data.states)).numpy()
    centres = obj.basis.centres.numpy()
    cands = candidate_actions(centres, z, data.actions, np.array([-2.0]), np.array([2.0]), 5, 0)
    assert cands.shape == (obj.basis.k, 5, 1)
    assert cands[0, :, 0].tolist() == [-2.0, -1.0, 0.0, 1.0, 2.0]
    two = np.concatenate([data.actions, -0.5 * data.actions], 1)
    wide = candidate_actions(centres, z, two, np.array([-2.0, -1.0]), np.array([2.0, 1.0]), 5, 0)
    assert wide.shape == (obj.basis.k, 16, 2)
    assert bool((np.abs(wide[:, :8]) <= [2.0, 1.0]).all())  # the Sobol set fills the box
    nearest = np.argmin(((z - centres[0]) ** 2).sum(1))
    assert (
        two[nearest].tolist() in wide[0, 8:].tolist()
    )  # and the actions logged nearest the centre follow


def test_value_iteration_is_a_fixed_point_and_beats_every_held_action():
    obj, _, data, _ = _problem(steps=2)
    cands = candidate_actions(
        obj.basis.centres.numpy(),
        obj.dynamics.z(torch.as_tensor(data.states)).numpy(),
        data.actions,
        np.array([-2.0]),
        np.array([2.0]),
        5,
        0,
    )
    greedy, v, sweeps = value_iteration(obj, cands, tol=1e-10)
    assert 1 < sweeps < 5000
    r, idx, w, _ = obj.backup(torch.as_tensor(greedy))
    backed = r + obj.discount * (w * torch.as_tensor(v)[idx]).sum(1)
    assert np.allclose(backed.detach().numpy(), v, atol=1e-6)
    for level in (-2.0, 0.0, 2.0):
        held = torch.full((obj.basis.k, 1), level, dtype=torch.float64)
        r, idx, w, _ = obj.backup(held)
        p = obj.basis.matrix(idx, w)
        v_held = obj._solve(r.detach(), p.detach())[0].numpy()
        assert bool((v_held <= v + 1e-6).all())


def test_the_input_guard_sends_unlogged_actions_to_the_unknown_state():
    obj, _, data, _ = _problem(guard=True)
    s = torch.as_tensor(data.states[:200])
    logged = obj.input_unknown(s, torch.as_tensor(data.actions[:200]))
    assert float(logged.median()) < 0.05
    far = obj.input_unknown(
        s + torch.tensor([0.0, 30.0], dtype=torch.float64), torch.as_tensor(data.actions[:200])
    )
    assert float(far.min()) > 0.99
    _, _, known = obj.rollout(s, torch.as_tensor(data.actions[:200]))
    assert bool((known <= 1.0).all()) and bool((known > 0.0).all())
    r, idx, w, wu = obj.backup(torch.as_tensor(data.actions[:200]), s)
    assert float((w.sum(1) + wu).max()) <= 1.0 + 1e-12


def test_action_variety_tells_exploration_from_demonstrations():
    cfg = load_setup(None)
    low, high = np.array([-2.0]), np.array([2.0])
    varieties = {}
    for kind in ('random', 'noisy-energy'):
        data = generate(cfg, episodes=10, steps=200, behavior=kind, seed=0)
        z = data.states / data.states.std(0)
        varieties[kind] = action_variety(z, data.actions, low, high, 0)
    assert varieties['random'] > 0.8 > 0.6 > varieties['noisy-energy']
    constant = np.zeros((500, 1))
    assert (
        action_variety(np.random.default_rng(0).normal(size=(500, 2)), constant, low, high, 0)
        == 0.0
    )
