"""
Policy search through model rollouts: the reward fit, the model's LQR, the objective.

On a linear system with a quadratic reward, where one linear expert is the exact model: r̂ is
exact, the model's LQR is the discounted LQR of the true system, the gradient of Ĵ through the
rollout is the finite difference of Ĵ, and the support penalty acts only outside the data.
"""

from __future__ import annotations

from linear_rollout import (A, assert_finite_difference, B, GAMMA, linear_data, linear_objective,
                            Q, R)
import numpy as np
from poem_ros.core.dataset import Transitions
from poem_ros.core.local_dynamics import Kinematics
from poem_ros.core.policies import LinearActor
from poem_ros.core.rollout import (fit_quadratic_reward, least_squares, model_lqr, reward_weights,
                                   RolloutObjective)
import pytest
from scipy.linalg import solve_discrete_are
import torch


@pytest.fixture(scope='module')
def linear() -> tuple[Transitions, RolloutObjective]:
    data = linear_data()
    return data, linear_objective(data)


def test_the_quadratic_reward_is_exact_for_a_quadratic_reward(linear) -> None:
    data, obj = linear
    with torch.no_grad():
        pred = obj.reward(torch.as_tensor(data.states[:50]), torch.as_tensor(data.actions[:50]),
                          torch.as_tensor(data.next_states[:50]))
    np.testing.assert_allclose(pred.numpy(), data.rewards[:50], atol=1e-7)
    assert fit_quadratic_reward(obj.dynamics, data, 1e-10, focus=3.0)[1] > 1 - 1e-9


def test_reward_weights_favour_the_best_rewards() -> None:
    w = reward_weights(np.array([-3.0, -1.0, -2.0]), 2.0)
    assert w[1] == 1.0 and w[1] > w[2] > w[0]
    np.testing.assert_array_equal(reward_weights(np.array([-3.0, -1.0]), 0.0), [1.0, 1.0])


def test_the_models_lqr_is_the_discounted_lqr_of_the_true_system(linear) -> None:
    data, obj = linear
    lqr = model_lqr(obj, data.states[0] * 0.1, data.actions[0])
    # the reward of the state reached: cost (Ax + Bu)ᵀQ(Ax + Bu) + uᵀRu, an LQR with a cross term
    q, r, s = A.T @ Q @ A, R + B.T @ Q @ B, A.T @ Q @ B
    root = np.sqrt(GAMMA)
    p = solve_discrete_are(root * A, root * B, q, r, s=s)
    gain = np.linalg.solve(r + GAMMA * B.T @ p @ B, GAMMA * B.T @ p @ A + s.T)
    np.testing.assert_allclose(lqr.gain, gain, rtol=1e-4, atol=1e-6)
    np.testing.assert_allclose(lqr.offset, 0.0, atol=1e-5)
    assert lqr.residual < 1e-3


def test_the_rest_actions_least_squares_has_the_same_bits_whatever_the_memory_layout() -> None:
    rng = np.random.default_rng(0)
    jac, gap = torch.as_tensor(rng.normal(size=(14, 7))), torch.as_tensor(rng.normal(size=14))
    answers = set()
    for shift in range(64):   # allocations in between move where the copies land
        kept = [torch.empty(shift % 17 + 1) for _ in range(shift % 5)]
        answers.add(least_squares(jac.clone(), gap.clone()).numpy().tobytes())
        del kept
    assert len(answers) == 1
    numpy_answer = np.linalg.lstsq(jac.numpy(), gap.numpy(), rcond=None)[0]
    np.testing.assert_allclose(np.frombuffer(answers.pop()), numpy_answer, atol=1e-12)


def test_the_gradient_through_the_rollout_is_the_finite_difference(linear) -> None:
    _, obj = linear
    actor = LinearActor(2, 1, 'full', torch.tensor([[-1.0, -0.5]]), None, offset=True)
    actor.zero_grad()
    j = obj.backward(actor)
    grad = actor.gain.grad.clone()
    assert_finite_difference(obj, actor, grad)
    assert j == pytest.approx(obj.evaluate(actor))


def test_the_support_penalty_acts_outside_the_data_only(linear) -> None:
    _, obj = linear
    inside = obj.unsupported(torch.zeros(1, 2, dtype=torch.float64),
                             torch.zeros(1, 1, dtype=torch.float64))
    outside = obj.unsupported(torch.full((1, 2), 4.0, dtype=torch.float64),
                              torch.zeros(1, 1, dtype=torch.float64))
    assert float(inside) < 0.05 and float(outside) > 10.0
    held = LinearActor(2, 1, 'full', torch.zeros(1, 2), None)
    ret, paid = obj.returns(held)
    assert float(paid.mean()) < 0.5 * float(-ret.mean())


def test_kinematics_move_positions_by_the_trapezoid_of_the_velocities() -> None:
    kin = Kinematics((0, 1), (2, 3), 0.1)
    states = torch.tensor([[1.0, 2.0, 1.0, -2.0]], dtype=torch.float64)
    predicted = torch.tensor([[9.0, 9.0, 3.0, 0.0]], dtype=torch.float64)
    out = kin.integrate(states, predicted)
    np.testing.assert_allclose(out.numpy(), [[1.2, 1.9, 3.0, 0.0]])
