"""
What is known of each system, in one place: the pendulum and the LQR behind one :class:`System`.

A System owns its dimensions, joint names and state fields, action limits, which state entries are
angles (and so the mixture's representation), its reward, whether ground truth exists and how to
judge a policy with it, and the names of its scores. Nothing outside this package asks a system for
its name to decide what to do; it asks the system.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, ClassVar, TYPE_CHECKING

import numpy as np
from poem_ros.envs import lqr as lqr_mod
from poem_ros.envs import pendulum as pend
from poem_ros.envs.lqr import InitialStates, lqr_step, LQRParams, UnstableGainError
from poem_ros.envs.pendulum import energy_swingup_policy, pendulum_step, PendulumParams, Policy
from poem_ros.errors import ConfigError, PoemError, SingularSystemError, UsageError

if TYPE_CHECKING:
    from poem_ros.core.dataset import Transitions
    from poem_ros.core.representation import StateMap
    from poem_ros.settings import Setup

__all__ = [
    'System',
    'PendulumSystem',
    'LQRSystem',
    'RobotSystem',
    'RobotParams',
    'NoGroundTruthError',
    'box_grid',
    'pendulum_system',
    'lqr_system',
    'as_system',
    'make_system',
    'robot_system',
    'robot_reward',
    'random_policy',
    'noisy_linear_policy',
    'noisy_expert_policy',
    'zero_policy',
    'behaviour_policy',
    'sweep_levels',
    'RewardFn',
]

RewardFn = Callable[[np.ndarray, np.ndarray], np.ndarray]


@dataclass(frozen=True)
class System:
    """
    A batch simulator with what is known of it.

    ``step(states (n, ds), actions (n, da)) -> (next, reward)``.

    ``action_low``/``action_high`` are (da,) arrays, ±inf where actions are unbounded (LQR). The
    class attributes: ``state_fields`` the JointState fields of a state (positions, then
    velocities), ``angles`` the state entries that are angles, ``model_score`` the key under which
    `poem evaluate` shows the model's Ĵ, ``score_is_return`` whether :meth:`score` is a return a
    recorded episode from µ0 can be compared with, ``grid_data`` whether :meth:`grid` makes a
    dataset.
    """

    name: ClassVar[str] = ''
    state_fields: ClassVar[tuple[str, ...]] = ('position',)
    angles: ClassVar[tuple[int, ...]] = ()
    model_score: ClassVar[str] = 'j_hat'
    score_is_return: ClassVar[bool] = False
    grid_data: ClassVar[bool] = False

    state_dim: int
    action_dim: int
    action_low: np.ndarray
    action_high: np.ndarray
    params: Any

    def step(self, states: np.ndarray, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Advance every row one step."""
        raise NotImplementedError

    def reward(self, states: np.ndarray, actions: np.ndarray) -> np.ndarray:
        """r(s, a) of every row, as :meth:`step` computes it."""
        return self.step(states, actions)[1]

    def advance(
        self, states: np.ndarray, actions: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """
        Return :meth:`step` and whether each step ended its episode (a pole that fell).

        Never, unless the task says.
        """
        nxt, reward = self.step(states, actions)
        return nxt, reward, np.zeros(reward.shape[0], dtype=bool)

    @property
    def bounded(self) -> bool:
        """Whether every action component has finite limits."""
        return bool(np.all(np.isfinite(self.action_low)) and np.all(np.isfinite(self.action_high)))

    def clip_actions(self, actions: np.ndarray) -> np.ndarray:
        """Actions (n, da) clipped to the limits: the action the system really applies."""
        a = np.asarray(actions, dtype=np.float64).reshape(-1, self.action_dim)
        return np.clip(a, self.action_low, self.action_high)

    @property
    def joints(self) -> tuple[str, ...]:
        """Return the default joint names (``topics.joints`` maps others)."""
        per = len(self.state_fields)
        return tuple(f'x{i + 1}' for i in range(self.state_dim // per))

    def state_map(self, representation: str) -> StateMap:
        """
        Return the mixture's view of the raw state.

        The angles as (cos, sin) unless the representation is raw.
        """
        from poem_ros.core.representation import \
            StateMap  # torch: loaded only where a model is built
        return StateMap(self.state_dim, self.angles if representation in ('auto', 'angle') else ())

    def score(self, setup: Setup) -> str:
        """Return the key of :meth:`evaluate`'s output that judges a policy (higher is better)."""
        raise NotImplementedError

    def evaluate(self, setup: Setup, policy: Policy) -> dict[str, Any]:
        """Ground-truth figures of a deterministic policy."""
        raise NotImplementedError

    def true_values(self, setup: Setup, policy: Policy, states: np.ndarray) -> np.ndarray:
        """Return the true discounted value of the policy from each state."""
        raise NotImplementedError

    def true_gradient(self, setup: Setup, gain: np.ndarray, s0: np.ndarray) -> np.ndarray | None:
        """
        ∇J of the linear gradcheck policy with parameters ``gain``.

        None where J is infinite.
        """
        raise NotImplementedError

    def gradcheck_structure(self, setup: Setup) -> tuple[str, bool]:
        """(gain structure, bounded) of the linear policies poem gradcheck draws."""
        return 'full', self.bounded

    def showcase(self, setup: Setup, policy: Policy) -> dict[str, Any] | None:
        """Return a rollout worth plotting (time, angle, action, return, title), or None."""
        return None

    def start_box(self, setup: Setup) -> tuple[np.ndarray, np.ndarray]:
        """Return the start box of generated episodes: data.initial_low/high."""
        return _box(self, setup.data.initial_low, setup.data.initial_high)

    def state_box(self, setup: Setup) -> tuple[np.ndarray, np.ndarray]:
        """
        Return the whole box of states worth exploring (random data over all of it).

        The start box unless known.
        """
        return self.start_box(setup)

    def demo_box(self, setup: Setup) -> tuple[np.ndarray, np.ndarray]:
        """
        Where demonstrations of the task start (noisy-energy episodes).

        The start box unless the task says.
        """
        return self.start_box(setup)

    def judged_episodes(self, setup: Setup) -> tuple[np.ndarray, int]:
        """
        (start states, steps) of the episodes :meth:`evaluate` judges by.

        Which a deployment over topics runs too: µ0's fixed points for evaluate.steps unless the
        task says.
        """
        return (
            np.asarray(setup.initial_state.value, np.float64).reshape(-1, self.state_dim),
            setup.evaluate.steps,
        )

    def collect_box(self, setup: Setup) -> tuple[np.ndarray, np.ndarray]:
        """
        Where `poem demo --data random|behavior` starts its episodes.

        The whole state box unless the task ends outside a smaller one.
        """
        return self.state_box(setup)

    def grid(self, shape: tuple[int, ...]) -> Transitions:
        """Return a uniform grid dataset over states and actions, where the system has one."""
        raise UsageError(f'a grid dataset exists only for the pendulum, not system {self.name!r}; '
                         'generate episodes instead')

    def swing_up_policy(self) -> Policy:
        """Return the scripted expert behaviour ('energy'), where the system has one."""
        raise UsageError(
            "behavior 'energy' is the pendulum's swing-up; it has no meaning for system"
            f' {self.name!r}'
        )

    def bag_reward(self, setup: Setup) -> RewardFn:
        """
        Return the reward of a bag without a reward topic: topics.reward_function.

        'auto' is the system's own.
        """
        kind = setup.topics.reward_function
        if kind == 'auto':
            return self.reward
        if kind == 'pendulum':
            if self.state_dim != 2 or self.action_dim != 1:
                raise ConfigError(
                    'the pendulum reward needs a 2-D state (θ, θ̇), the system has'
                    f' {self.state_dim}'
                )
            params = PendulumParams.from_config(setup)
            return lambda s, a: pend.pendulum_reward(params, s, a)
        ds, da = self.state_dim, self.action_dim
        sysc = setup.system
        if len(sysc.Q) != ds * ds or len(sysc.R) != da * da:
            raise ConfigError(
                f'the quadratic reward needs system.Q with {ds * ds} and system.R with '
                f'{da * da} numbers (row-major)'
            )
        params = LQRParams(
            np.eye(ds),
            np.zeros((ds, da)),
            np.reshape(sysc.Q, (ds, ds)),
            np.reshape(sysc.R, (da, da)),
        )
        return lambda s, a: lqr_step(params, s, a)[1]


def _box(system: System, low: Any, high: Any) -> tuple[np.ndarray, np.ndarray]:
    """Return a start box as float arrays, checked against the state dimension."""
    low, high = np.asarray(low, dtype=np.float64), np.asarray(high, dtype=np.float64)
    if low.size != system.state_dim or high.size != system.state_dim:
        raise ConfigError(f'the start box needs {system.state_dim} numbers per bound for system '
                          f'{system.name!r}, got {low.size} and {high.size}: set data.initial_low/'
                          'initial_high (or initial_state.kind uniform with low/high for lqr)')
    return low, high


@dataclass(frozen=True)
class PendulumSystem(System):
    """
    Gymnasium's Pendulum-v1.

    State (θ, θ̇) from one joint's position and velocity, torque within ±max_torque.
    """

    name: ClassVar[str] = 'pendulum'
    state_fields: ClassVar[tuple[str, ...]] = ('position', 'velocity')
    angles: ClassVar[tuple[int, ...]] = (0,)
    score_is_return: ClassVar[bool] = True
    grid_data: ClassVar[bool] = True

    @property
    def joints(self) -> tuple[str, ...]:
        """Return the pendulum's one joint."""
        return ('pendulum_joint',)

    def step(self, states: np.ndarray, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """One Pendulum-v1 step."""
        return pendulum_step(self.params, states, actions)

    def reward(self, states: np.ndarray, actions: np.ndarray) -> np.ndarray:
        """Pendulum-v1's reward."""
        return pend.pendulum_reward(self.params, states, actions)

    def score(self, setup: Setup) -> str:
        """Return the return from hanging down over evaluate.steps steps."""
        return f'hanging_down_{setup.evaluate.steps}'

    def evaluate(self, setup: Setup, policy: Policy) -> dict[str, Any]:
        """Return the return from hanging down, and gymnasium's mean over seeded episodes."""
        ev = setup.evaluate
        return {
            self.score(setup): pend.hanging_down_return(self.params, policy, ev.steps),
            f'gym_mean_{ev.gym_steps}': pend.gym_mean_return(
                policy, ev.gym_episodes, ev.gym_steps, self.params
            ),
        }

    def true_values(self, setup: Setup, policy: Policy, states: np.ndarray) -> np.ndarray:
        """Discounted deterministic rollouts of evaluate.value_horizon steps."""
        steps = setup.evaluate.value_horizon
        rewards = pend.rollout(self.params, policy, states, steps)['rewards']
        return rewards @ (setup.gamma ** np.arange(steps))

    def true_gradient(self, setup: Setup, gain: np.ndarray, s0: np.ndarray) -> np.ndarray:
        """
        ∇J by central differences of discounted deterministic rollouts.

        Rollouts of u = limit·tanh(Ks/limit).
        """
        eps, steps = setup.gradcheck.fd_eps, setup.gradcheck.rollout_steps
        disc = setup.gamma ** np.arange(steps)
        limit = self.params.max_torque

        def j(theta: np.ndarray) -> float:
            def policy(s: np.ndarray) -> np.ndarray:
                return limit * np.tanh((s @ theta.reshape(1, -1).T) / limit)
            return float((pend.rollout(self.params, policy, s0, steps)['rewards'] @ disc).mean())

        basis = np.eye(gain.size)
        return np.array([(j(gain + eps * e) - j(gain - eps * e)) / (2 * eps) for e in basis])

    def showcase(self, setup: Setup, policy: Policy) -> dict[str, Any]:
        """
        Return the rollout from hanging down over evaluate.steps steps.

        θ wrapped so 0 is upright.
        """
        steps = setup.evaluate.steps
        tr = pend.rollout(self.params, policy, np.array([[np.pi, 0.0]]), steps)
        return {
            'time': np.arange(steps + 1) * self.params.dt,
            'angle': pend.wrap_angle(tr['states'][0, :, 0]),
            'action': tr['actions'][0, :, 0],
            'return': float(tr['rewards'].sum()),
            'title': (
                f"from hanging down: return {float(tr['rewards'].sum()):.1f} over {steps} steps"
            ),
        }

    def state_box(self, setup: Setup) -> tuple[np.ndarray, np.ndarray]:
        """Every angle, every speed up to ±max_speed."""
        return np.array([-np.pi, -self.params.max_speed]), np.array([np.pi, self.params.max_speed])

    def demo_box(self, setup: Setup) -> tuple[np.ndarray, np.ndarray]:
        """Return a swing-up starts near hanging rest: θ within π ± 0.3, θ̇ within ± 0.3."""
        return np.array([np.pi - 0.3, -0.3]), np.array([np.pi + 0.3, 0.3])

    def grid(self, shape: tuple[int, ...]) -> Transitions:
        """
        Return the thesis's uniform grid, one step each.

        Angles × velocities × torques.
        """
        from poem_ros.envs.generators import pendulum_grid
        if len(shape) != 3:
            raise UsageError(
                f'grid needs three sizes (angles, velocities, actions), got {list(shape)}'
            )
        return pendulum_grid(self.params, tuple(shape))

    def swing_up_policy(self) -> Policy:
        """Energy pumping with an LQR balance near upright."""
        return energy_swingup_policy(self.params)


@dataclass(frozen=True)
class LQRSystem(System):
    """
    x' = Ax + Bu, r = -(xᵀQx + uᵀRu).

    Positions only, unbounded actions, values and gradients in closed form.
    """

    name: ClassVar[str] = 'lqr'
    model_score: ClassVar[str] = 'J_hat'

    def step(self, states: np.ndarray, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """One unclipped linear step."""
        return lqr_step(self.params, states, actions)

    def score(self, setup: Setup) -> str:
        """Return the closed-form expected return."""
        return 'J_true'

    def initial_states(self, setup: Setup) -> InitialStates:
        """µ0 of the truth; 'data' starts fall back to the configured box."""
        init = setup.initial_state
        if init.kind == 'data':
            return InitialStates('uniform', low=np.asarray(setup.data.initial_low),
                                 high=np.asarray(setup.data.initial_high))
        if init.kind == 'fixed':
            return InitialStates(
                'fixed', points=np.asarray(init.value, np.float64).reshape(-1, self.state_dim)
            )
        return InitialStates('uniform', low=np.asarray(init.low), high=np.asarray(init.high))

    def evaluate(self, setup: Setup, policy: Policy) -> dict[str, Any]:
        """J of the policy (closed form for a linear gain, Monte Carlo otherwise) beside J*."""
        init, gamma = self.initial_states(setup), setup.gamma
        try:
            k_opt, _ = lqr_mod.optimal_gain(self.params, gamma)
        except np.linalg.LinAlgError as exc:
            raise SingularSystemError(
                'singular or unsolvable Riccati equation, so J* does not exist (is (A, B) '
                f'stabilisable?): {exc}'
            ) from None
        j_star = lqr_mod.expected_return(self.params, k_opt, gamma, init)
        gain = lqr_mod.linear_gain_of(policy, self.state_dim)
        out: dict[str, Any] = {'J_star': j_star}
        if gain is not None:
            out['gain'] = gain.reshape(-1).tolist()
            try:
                out['J_true'] = lqr_mod.expected_return(self.params, gain, gamma, init)
                out['stable'] = True
            except UnstableGainError:
                out['J_true'] = float('-inf')
                out['stable'] = False
        else:
            starts = init.sample(np.random.default_rng(0), 4000)
            out['J_true'] = float(
                lqr_mod.rollout_values(self.params, policy, starts, gamma).mean()
            )
            out['stable'] = bool(np.isfinite(out['J_true']))
        out['relative_gap'] = (
            (j_star - out['J_true']) / abs(j_star) if np.isfinite(out['J_true']) else float('inf')
        )
        return out

    def true_values(self, setup: Setup, policy: Policy, states: np.ndarray) -> np.ndarray:
        """−xᵀPx for a linear gain, discounted rollouts otherwise."""
        gain = lqr_mod.linear_gain_of(policy, self.state_dim)
        if gain is not None:
            p = lqr_mod.policy_value_matrix(self.params, gain, setup.gamma)
            return -np.einsum('ni,ij,nj->n', states, p, states)
        return lqr_mod.rollout_values(self.params, policy, states, setup.gamma)

    def true_gradient(self, setup: Setup, gain: np.ndarray, s0: np.ndarray) -> np.ndarray | None:
        """
        dJ/dK in closed form under µ0.

        A diagonal gain when the parameters are one per state.
        """
        ds, da = self.state_dim, self.action_dim
        diagonal = gain.size == ds == da
        k = np.diag(gain) if diagonal else gain.reshape(da, ds)
        try:
            truth = lqr_mod.expected_return_gradient(
                self.params, k, setup.gamma, self.initial_states(setup)
            )
        except UnstableGainError:
            return None
        return np.diag(truth) if diagonal else truth.reshape(-1)

    def gradcheck_structure(self, setup: Setup) -> tuple[str, bool]:
        """Diagonal gains when gradcheck draws one parameter per state, unbounded."""
        diagonal = len(setup.gradcheck.gain_mean) == self.state_dim == self.action_dim
        return ('diagonal' if diagonal else 'full'), False

    def start_box(self, setup: Setup) -> tuple[np.ndarray, np.ndarray]:
        """
        initial_state's box when µ0 is uniform (episodes start where J is measured).

        Else data's.
        """
        init = setup.initial_state
        if init.kind == 'uniform':
            return _box(self, init.low, init.high)
        return super().start_box(setup)


class NoGroundTruthError(PoemError):
    """A system known only from its logs: nothing to judge a policy with offline."""


_NO_TRUTH = (
    "system 'robot' has no ground truth: a learned actor is judged on the robot (poem demo, the"
    ' policy server) or in a simulator of it'
)


@dataclass(frozen=True)
class RobotParams:
    """
    A robot described by its joints.

    State = each of ``fields`` over every joint, in joint order.
    """

    joints: tuple[str, ...]
    fields: tuple[str, ...]
    angle_joints: tuple[str, ...]
    dt: float
    state_low: np.ndarray
    state_high: np.ndarray
    target: np.ndarray
    state_weights: np.ndarray
    action_weights: np.ndarray

    @classmethod
    def from_config(cls, setup: Setup) -> RobotParams:
        """
        Return the robot of ``setup.system`` (checked by the settings).

        With the reward's defaults filled in.
        """
        r = setup.system
        return cls.for_joints(
            setup, tuple(r.joints), tuple(r.angle_joints), tuple(r.state_fields), len(r.action_low)
        )

    @classmethod
    def for_joints(
        cls,
        setup: Setup,
        joints: tuple[str, ...],
        angle_joints: tuple[str, ...],
        fields: tuple[str, ...] = ('position', 'velocity'),
        action_dim: int | None = None,
    ) -> RobotParams:
        """
        Return these joints with the reward of ``setup.system``, checked against the sizes.

        Target 0, weight 1 on positions and 0.1 on the rest, 0.001 on actions where not given.
        """
        r = setup.system
        n = len(joints)
        ds, da = n * len(fields), len(r.action_low) if action_dim is None else action_dim
        weights = np.concatenate([np.full(n, 1.0 if f == 'position' else 0.1) for f in fields])
        for key, size in (
            ('reward_target', ds),
            ('reward_state_weights', ds),
            ('reward_action_weights', da),
        ):
            if len(getattr(r, key)) not in (0, size):
                raise ConfigError(
                    f'system.{key} needs {size} numbers (or none), got {len(getattr(r, key))}'
                )
        return cls(
            joints,
            fields,
            angle_joints,
            r.dt,
            np.asarray(r.state_low, np.float64),
            np.asarray(r.state_high, np.float64),
            np.asarray(r.reward_target or np.zeros(ds), np.float64),
            np.asarray(r.reward_state_weights, np.float64) if r.reward_state_weights else weights,
            np.asarray(r.reward_action_weights or np.full(da, 1e-3), np.float64),
        )

    @property
    def angles(self) -> tuple[int, ...]:
        """State entries that are unbounded angles: the positions of the angle joints."""
        at = self.fields.index('position') * len(self.joints)
        return tuple(at + self.joints.index(j) for j in self.angle_joints)


def robot_reward(params: RobotParams, states: np.ndarray, actions: np.ndarray) -> np.ndarray:
    """Return r = -Σ w (x - target)² - Σ c u², angle entries differenced on the circle."""
    x = np.asarray(states, np.float64).reshape(-1, params.target.size)
    u = np.asarray(actions, np.float64).reshape(-1, params.action_weights.size)
    d = x - params.target
    if params.angles:
        idx = list(params.angles)
        d[:, idx] = pend.wrap_angle(d[:, idx])
    return -(d ** 2 @ params.state_weights) - (u ** 2 @ params.action_weights)


@dataclass(frozen=True)
class RobotSystem(System):
    """Any robot: joints, state fields, command limits, a quadratic reward to a target state."""

    name: ClassVar[str] = 'robot'
    score_is_return: ClassVar[bool] = True

    @property
    def state_fields(self) -> tuple[str, ...]:  # type: ignore[override]
        """Return the configured JointState fields of the state."""
        return self.params.fields

    @property
    def angles(self) -> tuple[int, ...]:  # type: ignore[override]
        """Return the angle joints' position entries."""
        return self.params.angles

    @property
    def joints(self) -> tuple[str, ...]:
        """system.joints."""
        return self.params.joints

    def step(self, states: np.ndarray, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """No simulator: a robot is known from its bags only."""
        raise UsageError(
            "system 'robot' has no simulator to step: learn from its bags (poem fit BAG), and"
            ' judge actors on the robot (poem demo, the policy server)'
        )

    def reward(self, states: np.ndarray, actions: np.ndarray) -> np.ndarray:
        """Return the quadratic reward to system.reward_target."""
        return robot_reward(self.params, states, actions)

    def score(self, setup: Setup) -> str:
        """Return the closed-loop return a recorded episode measures."""
        return 'return'

    def evaluate(self, setup: Setup, policy: Policy) -> dict[str, Any]:
        """No ground truth offline."""
        raise NoGroundTruthError(_NO_TRUTH)

    def true_values(self, setup: Setup, policy: Policy, states: np.ndarray) -> np.ndarray:
        """No ground truth offline."""
        raise NoGroundTruthError(_NO_TRUTH)

    def true_gradient(self, setup: Setup, gain: np.ndarray, s0: np.ndarray) -> np.ndarray | None:
        """No ground truth offline."""
        raise NoGroundTruthError(_NO_TRUTH)

    def state_box(self, setup: Setup) -> tuple[np.ndarray, np.ndarray]:
        """system.state_low/high: where an actor is checked before it is served."""
        p = self.params
        if not p.state_low.size:
            raise ConfigError(
                'system robot needs system.state_low and system.state_high (one number per state'
                ' entry): the box of states an actor is checked on before the policy server'
                ' serves it'
            )
        return p.state_low, p.state_high


def box_grid(low: np.ndarray, high: np.ndarray, per_axis: int) -> np.ndarray:
    """Every point of a ``per_axis``-point grid over the box [low, high], (per_axis ** ds, ds)."""
    mesh = np.meshgrid(
        *[np.linspace(lo, hi, per_axis) for lo, hi in zip(low, high)], indexing='ij'
    )
    return np.stack([m.reshape(-1) for m in mesh], axis=1)


def pendulum_system(params: PendulumParams | None = None) -> PendulumSystem:
    """Return the Pendulum-v1 system (state (θ, θ̇), torque limited to ±max_torque)."""
    p = params or PendulumParams()
    return PendulumSystem(2, 1, np.array([-p.max_torque]), np.array([p.max_torque]), p)


def lqr_system(params: LQRParams) -> LQRSystem:
    """Return the linear-quadratic system, unbounded actions."""
    da = params.action_dim
    return LQRSystem(params.state_dim, da, np.full(da, -np.inf), np.full(da, np.inf), params)


def as_system(obj: System | PendulumParams | LQRParams) -> System:
    """Accept a System or the parameters of one."""
    if isinstance(obj, System):
        return obj
    if isinstance(obj, PendulumParams):
        return pendulum_system(obj)
    if isinstance(obj, LQRParams):
        return lqr_system(obj)
    raise TypeError(f'expected a System, PendulumParams or LQRParams, got {type(obj).__name__}')


def robot_system(
    params: RobotParams, action_low: np.ndarray, action_high: np.ndarray
) -> RobotSystem:
    """Return a robot with its command limits."""
    low, high = np.asarray(action_low, np.float64), np.asarray(action_high, np.float64)
    return RobotSystem(len(params.joints) * len(params.fields), low.size, low, high, params)


_FACTORIES: dict[str, Callable[[Setup], System]] = {
    'pendulum': lambda s: pendulum_system(PendulumParams.from_config(s)),
    'lqr': lambda s: lqr_system(LQRParams.from_config(s)),
    'robot': lambda s: robot_system(
        RobotParams.from_config(s), s.system.action_low, s.system.action_high
    ),
    'mujoco': lambda s: _mujoco(s),
}


def _mujoco(setup: Setup) -> System:
    """Return the MuJoCo system (mujoco is imported only where a model is used)."""
    from poem_ros.envs.mujoco_system import mujoco_system
    return mujoco_system(setup)


def make_system(setup: Setup) -> System:
    """Return the system that ``setup.system`` describes."""
    return _FACTORIES[setup.system.name](setup)


def random_policy(system: System, rng: np.random.Generator, std: float) -> Policy:
    """Uniform actions in the limits; N(0, std²) per component where the limits are infinite."""
    def policy(states: np.ndarray) -> np.ndarray:
        """Ignore the states and draw one action per row."""
        n = np.asarray(states).reshape(-1, system.state_dim).shape[0]
        if system.bounded:
            return rng.uniform(system.action_low, system.action_high, size=(n, system.action_dim))
        return rng.normal(0.0, std, size=(n, system.action_dim))
    return policy


def noisy_linear_policy(
    system: System, gain: np.ndarray, noise_std: float, rng: np.random.Generator
) -> Policy:
    """Return u = Kx + N(0, noise_std²): a linear behaviour with the exploration the data needs."""
    K = np.asarray(gain, dtype=np.float64).reshape(system.action_dim, system.state_dim)

    def policy(states: np.ndarray) -> np.ndarray:
        """Linear action plus fresh Gaussian noise per row."""
        x = np.asarray(states, dtype=np.float64).reshape(-1, system.state_dim)
        return x @ K.T + rng.normal(0.0, noise_std, size=(x.shape[0], system.action_dim))
    return policy


def noisy_expert_policy(system: System, expert: Policy, noise_std: float, slip: float,
                        rng: np.random.Generator) -> Policy:
    """
    Return a person's demonstrations.

    The expert's action plus N(0, noise_std²), and on a ``slip`` fraction of rows a uniform random
    action instead.
    """
    explore = random_policy(system, rng, noise_std)

    def policy(states: np.ndarray) -> np.ndarray:
        """Noisy expert actions, some rows replaced by random ones."""
        u = expert(states)
        u = u + rng.normal(0.0, noise_std, size=u.shape)
        slipped = rng.random(u.shape[0]) < slip
        return np.where(slipped[:, None], explore(states), u)
    return policy


def zero_policy(system: System) -> Policy:
    """Return always u = 0."""
    def policy(states: np.ndarray) -> np.ndarray:
        """Zeros (n, da)."""
        n = np.asarray(states).reshape(-1, system.state_dim).shape[0]
        return np.zeros((n, system.action_dim))
    return policy


def sweep_levels(system: System, count: int) -> np.ndarray:
    """
    ``count`` equally spaced actions (count, da) from the lower to the upper limit.

    The action grid the 'sweep' behaviour cycles through, one level per episode.
    """
    if not system.bounded:
        raise ConfigError(
            f"behavior 'sweep' needs bounded actions; system {system.name!r} has none"
        )
    return np.linspace(system.action_low, system.action_high, count)


def behaviour_policy(
    setup: Setup, system: System, rng: np.random.Generator, kind: str | None = None
) -> Policy:
    """
    Return the behaviour of ``setup.behavior`` (or ``kind``).

    Random | noisy-linear | energy | noisy-energy | zero.

    'random' is uniform in the action limits, or N(0, noise_std²) for unbounded (LQR) actions;
    'noisy-linear' is u = Kx + N(0, noise_std²) with K the row-major 'gain' (da, ds); 'energy' is
    the system's scripted swing-up (pendulum only).
    """
    beh = setup.behavior
    kind = kind or beh.kind
    if kind == 'random':
        return random_policy(system, rng, beh.noise_std)
    if kind == 'noisy-linear':
        return noisy_linear_policy(
            system, np.asarray(beh.gain, dtype=np.float64), beh.noise_std, rng
        )
    if kind == 'energy':
        return system.swing_up_policy()
    if kind == 'noisy-energy':
        return noisy_expert_policy(system, system.swing_up_policy(), beh.noise_std, beh.slip, rng)
    if kind == 'mixed':
        raise UsageError(
            "behavior 'mixed' is a dataset of several behaviours' episodes, which poem generate"
            ' makes; a behaviour node runs one behaviour (run one node per behaviour and record'
            ' them all)'
        )
    if kind == 'zero':
        return zero_policy(system)
    if kind == 'sweep':
        raise UsageError(
            "behavior 'sweep' holds one action level per episode, which only the behaviour node "
            'can do (it sees episode starts); offline, poem generate --grid gives the same data'
        )
    raise UsageError(
        f'behavior.kind must be random, noisy-linear, energy, noisy-energy or zero, got {kind!r}'
    )
