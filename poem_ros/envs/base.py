"""
The interface every system fills in: :class:`System`, a batch simulator with what is known of it.

A System owns its dimensions, joint names and state fields, action limits, which state entries are
angles (and so the mixture's representation), its reward, whether ground truth exists and how to
judge a policy with it, and the names of its scores. It is built once from the sections it reads
(:class:`~poem_ros.envs.settings.SystemSections`: its own ``system`` section, µ0, the start box,
the ground truth's protocol) and answers from them, never handed the whole configuration again.
The systems themselves (the pendulum, the LQR, a robot, a MuJoCo model) subclass it;
:func:`~poem_ros.envs.systems.make_system` picks one. This module knows none of them: the rewards
a bag may name (``topics.reward_function``) are registered by envs/systems.py in
:data:`BAG_REWARDS`.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any, ClassVar, TYPE_CHECKING

import numpy as np
from poem_ros.envs.settings import SystemSections
from poem_ros.errors import ConfigError, UsageError

if TYPE_CHECKING:
    from poem_ros.core.dataset import Transitions
    from poem_ros.core.representation import StateMap

__all__ = ['System', 'Policy', 'RewardFn', 'BAG_REWARDS', 'checked_box', 'checked_joints']

Policy = Callable[[np.ndarray], np.ndarray]
"""A deterministic policy: states (n, ds) to actions (n, da)."""

RewardFn = Callable[[np.ndarray, np.ndarray], np.ndarray]
"""r(states (n, ds), actions (n, da)) -> (n,)."""

BAG_REWARDS: dict[str, Callable[[System], RewardFn]] = {}
"""``topics.reward_function`` (other than 'auto') → the reward it names on a system."""


@dataclass(frozen=True)
class System:
    """
    A batch simulator with what is known of it.

    ``step(states (n, ds), actions (n, da)) -> (next, reward)``.

    ``action_low``/``action_high`` are (da,) arrays, ±inf where actions are unbounded (LQR). The
    class attributes: ``state_fields`` the JointState fields of a state (positions, then
    velocities), ``angles`` the state entries that are angles, ``translations`` those the task is
    invariant to (a floating base's position along the ground: left out of the model),
    ``model_score`` the key under which `poem evaluate` shows the model's Ĵ, ``score_is_return``
    whether :meth:`score` is a return a recorded episode from µ0 can be compared with,
    ``grid_data`` whether :meth:`grid` makes a dataset. ``sections`` are what it was built
    from and answers with (the defaults are a Setup's).
    """

    name: ClassVar[str] = ''
    state_fields: ClassVar[tuple[str, ...]] = ('position',)
    angles: ClassVar[tuple[int, ...]] = ()
    translations: ClassVar[tuple[int, ...]] = ()
    model_score: ClassVar[str] = 'j_hat'
    score_is_return: ClassVar[bool] = False
    grid_data: ClassVar[bool] = False

    state_dim: int
    action_dim: int
    action_low: np.ndarray
    action_high: np.ndarray
    params: Any
    sections: SystemSections = field(default_factory=SystemSections)

    def step(self, states: np.ndarray, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Advance every row one step."""
        raise NotImplementedError

    def check_simulator(self) -> None:
        """Refuse, in one line that says what would do, where there is nothing to step."""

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
    def action_names(self) -> tuple[str, ...]:
        """Return each command entry's name where no joint names it: ``actuator_0`` ...."""
        return tuple(f'actuator_{i}' for i in range(self.action_dim))

    @property
    def joints(self) -> tuple[str, ...]:
        """Return the default joint names (``topics.joints`` maps others)."""
        per = len(self.state_fields)
        return tuple(f'x{i + 1}' for i in range(self.state_dim // per))

    def state_map(self, representation: str) -> StateMap:
        """
        Return the mixture's view of the raw state.

        The angles as (cos, sin) unless the representation is raw; the translations left out.
        """
        from poem_ros.core.representation import StateMap  # torch: only where a model is built
        angles = self.angles if representation in ('auto', 'angle') else ()
        return StateMap(self.state_dim, tuple(angles), tuple(self.translations))

    def score(self) -> str:
        """Return the key of :meth:`evaluate`'s output that judges a policy (higher is better)."""
        raise NotImplementedError

    def evaluate(self, policy: Policy) -> dict[str, Any]:
        """Ground-truth figures of a deterministic policy."""
        raise NotImplementedError

    def true_values(self, policy: Policy, states: np.ndarray) -> np.ndarray:
        """Return the true discounted value of the policy from each state."""
        raise NotImplementedError

    def true_gradient(self, gain: np.ndarray, s0: np.ndarray) -> np.ndarray | None:
        """
        ∇J of the linear gradcheck policy with parameters ``gain``.

        None where J is infinite.
        """
        raise NotImplementedError

    def gradcheck_structure(self) -> tuple[str, bool]:
        """(gain structure, bounded) of the linear policies poem gradcheck draws."""
        return 'full', self.bounded

    def showcase(self, policy: Policy) -> dict[str, Any] | None:
        """Return a rollout worth plotting (time, angle, action, return, title), or None."""
        return None

    def start_box(self) -> tuple[np.ndarray, np.ndarray]:
        """Return the start box of generated episodes: data.initial_low/high."""
        data = self.sections.data
        return checked_box(self, data.initial_low, data.initial_high)

    def state_box(self) -> tuple[np.ndarray, np.ndarray]:
        """
        Return the whole box of states worth exploring (random data over all of it).

        The start box unless known.
        """
        return self.start_box()

    def demo_box(self) -> tuple[np.ndarray, np.ndarray]:
        """
        Where demonstrations of the task start (noisy-energy episodes).

        The start box unless the task says.
        """
        return self.start_box()

    def judged_episodes(self) -> tuple[np.ndarray, int]:
        """
        (start states, steps) of the episodes :meth:`evaluate` judges by.

        Which a deployment over topics runs too: µ0's fixed points for evaluate.steps unless the
        task says.
        """
        return (
            np.asarray(self.sections.initial_state.value, np.float64).reshape(-1, self.state_dim),
            self.sections.evaluate.steps,
        )

    def collect_box(self) -> tuple[np.ndarray, np.ndarray]:
        """
        Where `poem demo --data random|behavior` starts its episodes.

        The whole state box unless the task ends outside a smaller one.
        """
        return self.state_box()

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

    def bag_reward(self, kind: str) -> RewardFn:
        """
        Return the reward of a bag without a reward topic: ``kind`` is topics.reward_function.

        'auto' is the system's own; the others are registered in :data:`BAG_REWARDS`.
        """
        return self.reward if kind == 'auto' else BAG_REWARDS[kind](self)


def checked_box(system: System, low: Any, high: Any) -> tuple[np.ndarray, np.ndarray]:
    """Return a start box as float arrays, checked against the state dimension."""
    low, high = np.asarray(low, dtype=np.float64), np.asarray(high, dtype=np.float64)
    if low.size != system.state_dim or high.size != system.state_dim:
        raise ConfigError(f'the start box needs {system.state_dim} numbers per bound for system '
                          f'{system.name!r}, got {low.size} and {high.size}: set data.initial_low/'
                          'initial_high (or initial_state.kind uniform with low/high for lqr)')
    return low, high


def checked_joints(system: System, names: Sequence[str]) -> tuple[str, ...]:
    """
    Return the joints of the state: ``names`` (topics.joints), or the system's own where empty.

    Refused where a joint is named twice or they do not make the system's state dimension.
    """
    joints = tuple(names) or system.joints
    if len(set(joints)) != len(joints):
        raise ConfigError(f'topics.joints names a joint twice: {list(joints)}')
    if len(joints) * len(system.state_fields) != system.state_dim:
        per = ' and '.join(system.state_fields)
        raise ConfigError(f'topics.joints names {len(joints)} joint(s) ({per} each) but system '
                          f"'{system.name}' has state_dim {system.state_dim}")
    return joints
