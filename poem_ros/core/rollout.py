"""
Policy search through rollouts of the mixture's local linear dynamics, held to the data.

The cost of a backup grows polynomially in the number of joints: no basis has to cover the state
space. Ĵ = mean over µ0 of Σ_t γ^t [r̂_t − penalty · softplus((floor − log p(x_t)) / width)]
along T model steps of the actor, x_t = (z(φ(s)), z(a)) the model input and log p its density
under the mixture (the trust region: nothing inside the data, a pull back that grows outside it).
r̂ is a quadratic in the model input fitted to the logged rewards by least squares (exact for the
robot reward). The actor starts from a discounted LQR on the model linearised where r̂ is largest
(:func:`model_lqr`) and ascends the exact gradient of Ĵ (backpropagation through the rollout).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from poem_ros.core.critic import TdCritic
from poem_ros.core.dataset import Transitions
from poem_ros.core.ensemble import EnsembleDynamics
from poem_ros.core.local_dynamics import LocalDynamics
from poem_ros.errors import DataError
from scipy.linalg import solve_discrete_are
import torch
from torch import nn

__all__ = [
    'QuadraticReward',
    'fit_quadratic_reward',
    'RolloutObjective',
    'LqrStart',
    'model_lqr',
    'least_squares',
    'model_inputs',
]


def model_inputs(dynamics: LocalDynamics, states: torch.Tensor,
                 actions: torch.Tensor) -> torch.Tensor:
    """Return (z(φ(s)), z(a)), the mixture's input, actions clipped as the robot clips them."""
    return dynamics.inputs(states, actions)


def _quadratic_features(y: torch.Tensor) -> torch.Tensor:
    """[1, y, y_i y_j for i ≤ j] per row."""
    i, j = torch.triu_indices(y.shape[1], y.shape[1])
    return torch.cat([torch.ones_like(y[:, :1]), y, y[:, i] * y[:, j]], dim=1)


@dataclass
class QuadraticReward:
    """
    r̂(s, a, s′) = c + gᵀy + Σ_{i≤j} h_ij y_i y_j over y = (z(φ(s)), z(a), z(φ(s′))).

    A reward of the state reached (as MuJoCo tasks compute it) is as quadratic as one of the state
    left.
    """

    dynamics: LocalDynamics
    coef: torch.Tensor

    def inputs(self, states: torch.Tensor, actions: torch.Tensor,
               next_states: torch.Tensor) -> torch.Tensor:
        """Return y for rows of a transition."""
        return torch.cat([model_inputs(self.dynamics, states, actions),
                          self.dynamics.z(next_states)], dim=-1)

    def __call__(self, states: torch.Tensor, actions: torch.Tensor,
                 next_states: torch.Tensor) -> torch.Tensor:
        """Return r̂ for rows of raw states, physical actions (clipped) and raw next states."""
        return _quadratic_features(self.inputs(states, actions, next_states)) @ self.coef


def reward_weights(rewards: np.ndarray, focus: float) -> np.ndarray:
    """
    Row weights exp(−focus · rank distance from the best reward), rank in [0, 1].

    ``focus`` 0 weighs every row alike; larger values fit r̂ most closely where rewards are high,
    where the actor will act (a reward that is not quadratic in the model's coordinates, such as
    one of a continuous joint's angle, is then right near its peak).
    """
    rank = np.argsort(np.argsort(-rewards)) / max(len(rewards) - 1, 1)
    return np.exp(-focus * rank)


def fit_quadratic_reward(dynamics: LocalDynamics, data: Transitions, ridge: float,
                         focus: float = 0.0) -> tuple[QuadraticReward, float]:
    """
    Weighted least squares of the logged rewards on the quadratic features of each transition.

    Weights by :func:`reward_weights`. Returns the model and its weighted R² on the same rows (1
    for the robot reward).
    """
    model = QuadraticReward(dynamics, torch.zeros(0, dtype=torch.float64))
    with torch.no_grad():
        phi = _quadratic_features(model.inputs(torch.as_tensor(data.states),
                                               torch.as_tensor(data.actions),
                                               torch.as_tensor(data.next_states)))
    r = torch.as_tensor(data.rewards, dtype=torch.float64)
    w = torch.as_tensor(reward_weights(data.rewards, focus))
    w = w / w.mean()
    eye = torch.eye(phi.shape[1], dtype=torch.float64)
    gram = (phi * w[:, None]).T @ phi + ridge * len(r) * eye
    model.coef = torch.linalg.solve(gram, (phi * w[:, None]).T @ r)
    resid = r - phi @ model.coef
    centre = float((w * r).sum() / w.sum())
    spread = float((w * (r - centre) ** 2).sum())
    r2 = 1.0 - float((w * resid ** 2).sum()) / spread if spread > 0 else 1.0
    return model, r2


@dataclass
class RolloutObjective:
    """
    Ĵ of an actor along ``horizon`` model steps from µ0, held to the data's support.

    Each step pays ``penalty`` · softplus((floor − log p(x)) / width) on top of r̂, x the model
    input: nothing inside the data, a pull back that grows with the distance outside it (MOPO's
    reward penalty, on the mixture's own density). With a ``critic`` the rollout ends in
    γ^T V(s_T), V fitted by TD(λ) to the rollouts of each gradient step (core/critic.py).
    """

    dynamics: LocalDynamics | EnsembleDynamics
    reward: QuadraticReward
    initial_states: torch.Tensor
    gamma: float
    horizon: int
    floor: float
    width: float
    penalty: float
    uncertainty: float = 0.0
    critic: TdCritic | None = None

    def unsupported(self, states: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        """Return softplus of how far the input's log-density lies below the floor (in widths)."""
        logp = self.dynamics.gmr.log_marginal(model_inputs(self.dynamics, states, actions))
        return torch.nn.functional.softplus((self.floor - logp) / self.width)

    def step(self, states: torch.Tensor,
             actions: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """
        Return the model's next states and the step's penalty.

        The trust region's, plus ``uncertainty`` · u(s, a) where the dynamics are an ensemble
        (the members' disagreement).
        """
        cost = self.penalty * self.unsupported(states, actions)
        if isinstance(self.dynamics, EnsembleDynamics):
            nxt, _, spread = self.dynamics.step_and_spread(states, actions)
            return nxt, cost + self.uncertainty * spread
        return self.dynamics.step(states, actions)[0], cost

    def _returns(self, act: nn.Module) -> tuple[torch.Tensor, torch.Tensor, list[torch.Tensor],
                                                list[torch.Tensor]]:
        """
        Return each start's Ĵ and penalty, the states s_0 … s_T and the rewards r̂ − penalty.

        States and rewards a tensor a step (what the critic learns from); Ĵ summed step by step
        in the order it always was.
        """
        states = [self.initial_states]
        rewards = []
        ret = torch.zeros(self.initial_states.shape[0], dtype=torch.float64)
        paid = torch.zeros(self.initial_states.shape[0], dtype=torch.float64)
        for t in range(self.horizon):
            actions = act(states[-1])
            nxt, cost = self.step(states[-1], actions)
            rewards.append(self.reward(states[-1], actions, nxt) - cost)
            ret = ret + self.gamma ** t * rewards[-1]
            paid = paid + self.gamma ** t * cost
            states.append(nxt)
        if self.critic is not None:
            ret = ret + self.gamma ** self.horizon * self.critic(states[-1])
        return ret, paid, states, rewards

    def returns(self, act: nn.Module) -> tuple[torch.Tensor, torch.Tensor]:
        """Return each start's penalised discounted return (with γ^T V(s_T)) and its penalty."""
        return self._returns(act)[:2]

    def evaluate(self, actor: nn.Module) -> float:
        """Ĵ without gradients."""
        with torch.no_grad():
            return float(self._returns(actor)[0].mean())

    def backward(self, actor: nn.Module, scale: float = 1.0) -> float:
        """
        Ĵ, and accumulate ``scale``·∇θĴ into the actor's .grad (through the rollout).

        With a critic, V then takes its rollout.critic_steps on this rollout's λ-returns.
        """
        ret, _, states, rewards = self._returns(actor)
        j = ret.mean()
        (scale * j).backward()
        if self.critic is not None:
            self.critic.update(torch.stack(states).detach(), torch.stack(rewards).detach(),
                               self.critic.settings.steps)
        return float(j.detach())

    def warm_up(self, actor: nn.Module) -> float:
        """Fit the critic to the actor's rollouts for rollout.critic_warmup steps; its loss."""
        if self.critic is None:
            return float('nan')
        with torch.no_grad():
            _, _, states, rewards = self._returns(actor)
        return self.critic.update(torch.stack(states), torch.stack(rewards),
                                  self.critic.settings.warmup)

    def state_dict(self) -> dict[str, Any]:
        """Return what changes as the actor is optimised (the critic), for a checkpoint."""
        return {} if self.critic is None else {'critic': self.critic.state_dict()}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restore :meth:`state_dict`'s tensors."""
        if self.critic is not None and 'critic' in state:
            self.critic.load_state_dict(state['critic'])


@dataclass(frozen=True)
class LqrStart:
    """The affine policy u = −K s + b of a discounted LQR on the linearised model."""

    gain: np.ndarray
    offset: np.ndarray
    state: np.ndarray
    action: np.ndarray
    residual: float


def _rest_peak(objective: RolloutObjective, start_state: torch.Tensor,
               start_action: torch.Tensor, steps: int = 300) -> tuple[torch.Tensor, torch.Tensor]:
    """
    Return a supported state the model can rest in, with a high reward there.

    Adam on r̂(s, a, f̂(s, a)) − ‖z(f̂(s, a)) − z(s)‖² − the step's penalties (the trust region's
    and the ensemble's), from a logged transition.
    """
    dyn = objective.dynamics
    s = start_state.clone().requires_grad_(True)
    a = start_action.clone().requires_grad_(True)
    opt = torch.optim.Adam([s, a], lr=0.01)
    spread = max(objective.penalty, 1e-12)
    for _ in range(steps):
        opt.zero_grad(set_to_none=True)
        nxt, cost = objective.step(s[None], a[None])
        gap = ((dyn.z(nxt) - dyn.z(s[None])) ** 2).sum()
        score = objective.reward(s[None], a[None], nxt)[0] - spread * gap - cost[0]
        (-score).backward()
        opt.step()
    with torch.no_grad():
        return s.detach(), dyn.clip(a.detach()[None])[0]


def _rest_action(dynamics: LocalDynamics, s: torch.Tensor, a: torch.Tensor,
                 iterations: int = 20) -> torch.Tensor:
    """Return the action that holds f̂(s, a) closest to s (Gauss–Newton, within the limits)."""
    for _ in range(iterations):
        jac = torch.autograd.functional.jacobian(
            lambda u: dynamics.step(s[None], u[None])[0][0], a
        )
        with torch.no_grad():
            gap = dynamics.step(s[None], a[None])[0][0] - s
            a = dynamics.clip(a - least_squares(jac, gap))
    return a


def least_squares(jac: torch.Tensor, gap: torch.Tensor) -> torch.Tensor:
    """
    Return the x of least ‖jac x − gap‖, the same bits whatever the memory layout.

    gelsd (SVD); torch's default on the CPU, gelsy, answers differently run to run.
    """
    return torch.linalg.lstsq(jac, gap[:, None], driver='gelsd').solution[:, 0]


def model_lqr(objective: RolloutObjective, start_state: np.ndarray,
              start_action: np.ndarray) -> LqrStart:
    """
    Discounted LQR on f̂ and r̂ expanded at a supported rest state of high reward.

    The linear-affine model δs′ = A δs + B δa + c and the quadratic cost −r̂(s, a, f̂(s, a)) are
    written over the augmented state (δs, 1) so the constant terms enter the gain; γ scales the
    system by √γ. The search for the rest state starts at a logged transition (the best one).
    Raises DataError where the Riccati equation has no stabilising solution.
    """
    dynamics, reward, gamma = objective.dynamics, objective.reward, objective.gamma
    ds, da = start_state.shape[0], start_action.shape[0]
    s_bar, a_star = _rest_peak(objective, torch.as_tensor(start_state),
                               torch.as_tensor(start_action))
    a_bar = _rest_action(dynamics, s_bar, a_star)
    step = lambda s, a: dynamics.step(s[None], a[None])[0][0]  # noqa: E731
    jac_s, jac_a = torch.autograd.functional.jacobian(step, (s_bar, a_bar))
    with torch.no_grad():
        c = (step(s_bar, a_bar) - s_bar).numpy()
    xa = torch.cat([s_bar, a_bar])

    def r_of(v: torch.Tensor) -> torch.Tensor:
        """r̂ of the model's transition from (s, a) = v."""
        s, a = v[None, :ds], v[None, ds:]
        return reward(s, a, dynamics.step(s, a)[0])[0]
    grad = torch.autograd.functional.jacobian(r_of, xa).numpy()
    hess = -torch.autograd.functional.hessian(r_of, xa).numpy()
    vals, vecs = np.linalg.eigh((hess + hess.T) / 2)
    hess = (vecs * np.maximum(vals, 1e-6 * max(vals.max(), 1e-12))) @ vecs.T
    m_ss, m_sa, m_aa = hess[:ds, :ds], hess[:ds, ds:], hess[ds:, ds:]
    g_s, g_a = grad[:ds], grad[ds:]
    const = float(grad @ np.linalg.solve(hess, grad)) + 1.0
    q = np.block([[m_ss, -g_s[:, None]], [-g_s[None], np.array([[const]])]])
    cross = np.vstack([m_sa, -g_a[None]])
    a_aug = np.block([[jac_s.numpy(), c[:, None]], [np.zeros((1, ds)), np.ones((1, 1))]])
    b_aug = np.vstack([jac_a.numpy(), np.zeros((1, da))])
    root = np.sqrt(gamma)
    try:
        p = solve_discrete_are(root * a_aug, root * b_aug, q, m_aa, s=cross)
    except (np.linalg.LinAlgError, ValueError) as exc:
        raise DataError(
            f'the learned model linearised at its rest state has no stabilising LQR ({exc})'
        ) from None
    bp = root * b_aug.T @ p
    k_aug = np.linalg.solve(m_aa + root * bp @ b_aug, root * bp @ a_aug + cross.T)
    gain, k0 = k_aug[:, :ds], k_aug[:, ds]
    offset = a_bar.numpy() + gain @ s_bar.numpy() - k0
    return LqrStart(gain, offset, s_bar.numpy(), a_bar.numpy(), float(np.linalg.norm(c)))
