"""
The sections the simulated systems read: the system, µ0, the behaviour, data, ground truth.

:class:`~poem_ros.settings.Setup` holds them under ``system``, ``initial_state``, ``behavior``,
``data``, ``evaluate`` and ``gradcheck``; the systems, generators and behaviours of envs/ read them
(evaluate and gradcheck: a system's true returns, values and gradients).
"""

from __future__ import annotations

from dataclasses import dataclass, field
import math
from typing import Protocol

from poem_ros.schema import BIG, SEED_MAX, setting

__all__ = [
    'SYSTEMS',
    'MUJOCO_TASKS',
    'STATE_FIELDS',
    'SystemSettings',
    'InitialStateSettings',
    'BehaviorSettings',
    'DataSettings',
    'EvaluateSettings',
    'GradcheckSettings',
    'SystemSections',
    'ReadsSystemSections',
    'ReadsGeneration',
    'GAMMA',
]

SYSTEMS = ('pendulum', 'lqr', 'robot', 'mujoco')
"""Every value of ``system.name``."""

MUJOCO_TASKS = ('inverted-double-pendulum', 'half-cheetah', 'hopper', 'walker2d', 'quadratic')
"""Every value of ``system.task`` (envs/mujoco_system.py implements them)."""

STATE_FIELDS = ('position', 'velocity', 'effort')
"""The JointState fields a robot's state may be made of (``system.state_fields``)."""


@dataclass(frozen=True)
class SystemSettings:
    """
    The system: its constants.

    pendulum: dt, g, m, l, max_torque, max_speed; lqr: dims and matrices; robot: joints, state
    fields, command limits, reward.
    """

    name: str = setting(
        'pendulum',
        'which system: pendulum (gymnasium Pendulum-v1), lqr, robot (any robot described by its'
        ' joints; no ground truth) or mujoco (a MuJoCo model; ground truth by rollouts in it)',
        choices=SYSTEMS,
    )
    model: str = setting(
        '',
        "mujoco: the MJCF file (or a URDF MuJoCo reads); empty with one of gymnasium's tasks"
        " (inverted-double-pendulum, half-cheetah, hopper, walker2d): gymnasium's own file",
    )
    task: str = setting(
        'inverted-double-pendulum',
        "mujoco: reward, termination and starts: inverted-double-pendulum (gymnasium's"
        " InvertedDoublePendulum-v5), half-cheetah, hopper, walker2d (gymnasium's v5 locomotion;"
        ' empty system.model: its own file) or quadratic (the reward_* keys, never terminates)',
        choices=MUJOCO_TASKS,
    )
    frame_skip: int = setting(
        5,
        'mujoco: physics steps per control step (the control period is frame_skip × the '
        "model's timestep; set system.dt to it)",
        minimum=1,
        maximum=1000,
    )
    dt: float = setting(
        0.05, 'seconds per step (the sim timer; pendulum integration step)', above=0.0,
        maximum=60.0
    )
    g: float = setting(10.0, 'pendulum: gravity (m/s²)', minimum=0.0, maximum=1000.0)
    m: float = setting(1.0, 'pendulum: mass (kg)', above=0.0, maximum=BIG)
    l: float = setting(1.0, 'pendulum: length (m)', above=0.0, maximum=BIG)
    max_torque: float = setting(
        2.0, 'pendulum: torque limit (N·m), actions are clipped to ±max_torque', above=0.0,
        maximum=BIG
    )
    max_speed: float = setting(
        8.0, 'pendulum: angular speed limit (rad/s)', above=0.0, maximum=BIG
    )
    state_dim: int = setting(2, 'lqr: state dimension', minimum=1, maximum=1000)
    action_dim: int = setting(2, 'lqr: action dimension', minimum=1, maximum=1000)
    A: tuple[float, ...] = setting(
        [1.2, 0.0, 0.0, 1.1], 'lqr: A (state_dim × state_dim, row-major)',
        minimum=-BIG, maximum=BIG
    )
    B: tuple[float, ...] = setting(
        [1.0, 0.0, 0.0, 1.0], 'lqr: B (state_dim × action_dim, row-major)',
        minimum=-BIG, maximum=BIG
    )
    Q: tuple[float, ...] = setting(
        [0.4, 0.0, 0.0, 0.8], 'lqr: state cost Q (row-major); r = -(xᵀQx + uᵀRu)',
        minimum=-BIG, maximum=BIG
    )
    R: tuple[float, ...] = setting(
        [1.0, 0.0, 0.0, 1.0], 'lqr: action cost R (row-major)', minimum=-BIG, maximum=BIG
    )
    episode_steps: int = setting(
        200, 'steps of a sim episode before it is truncated', minimum=1, maximum=10**6
    )
    joints: tuple[str, ...] = setting(
        [],
        'robot: joint names, in state order (the JointState names); mujoco: the model joints'
        ' of the state, in that order (empty: every slide and hinge; the rest stay out of the'
        ' state and the reward)',
    )
    state_fields: tuple[str, ...] = setting(
        ['position', 'velocity'],
        'robot: JointState fields of the state, in order (each over every joint)',
        choices=STATE_FIELDS,
    )
    angle_joints: tuple[str, ...] = setting(
        [],
        'robot: joints whose position is an unbounded angle (continuous): '
        '(cos, sin) in the model, wrapped in the reward',
    )
    action_low: tuple[float, ...] = setting(
        [], 'robot: lower command limit per actuator (the actions, in command order)',
        minimum=-BIG, maximum=BIG
    )
    action_high: tuple[float, ...] = setting(
        [], 'robot: upper command limit per actuator', minimum=-BIG, maximum=BIG
    )
    state_low: tuple[float, ...] = setting(
        [],
        'robot: lower corner of the state box an actor is checked on before it '
        'is served (one per state entry)',
        minimum=-BIG,
        maximum=BIG,
    )
    state_high: tuple[float, ...] = setting(
        [], 'robot: upper corner of that box', minimum=-BIG, maximum=BIG
    )
    position_low: tuple[float, ...] = setting(
        [],
        'soft lower position limit per joint (rad or m), in state order (system.joints, or '
        'topics.joints): the policy server cuts a command that pushes a joint further once it is '
        'within policy_server.position_margin of it (a continuous joint: -1e6); empty: no soft '
        'limits',
        minimum=-BIG,
        maximum=BIG,
    )
    position_high: tuple[float, ...] = setting(
        [],
        'soft upper position limit per joint (rad or m), as position_low (a continuous joint: '
        '1e6); empty: none',
        minimum=-BIG,
        maximum=BIG,
    )
    reward_target: tuple[float, ...] = setting(
        [], 'robot: target state of the quadratic reward (empty: zeros)', minimum=-BIG, maximum=BIG
    )
    reward_state_weights: tuple[float, ...] = setting(
        [],
        'robot: weight per state entry of the quadratic reward, '
        'r = -Σ w (x - target)² - Σ c u² (empty: 1 on positions, 0.1 on '
        'the rest)',
        minimum=0.0,
        maximum=BIG,
    )
    reward_action_weights: tuple[float, ...] = setting(
        [], 'robot: weight c per action of the quadratic reward (empty: 0.001)', minimum=0.0,
        maximum=BIG
    )


@dataclass(frozen=True)
class InitialStateSettings:
    """µ0: where J is measured from and where sim episodes start."""

    kind: str = setting(
        'fixed',
        'fixed points, a uniform box, or the episode starts found in the data',
        choices=('fixed', 'uniform', 'data'),
    )
    value: tuple[float, ...] = setting(
        [math.pi, 0.0], 'fixed: one or more states, concatenated', minimum=-BIG, maximum=BIG
    )
    low: tuple[float, ...] = setting(
        [-1.0, -1.0], 'uniform: lower corner of the box', minimum=-BIG, maximum=BIG
    )
    high: tuple[float, ...] = setting(
        [1.0, 1.0], 'uniform: upper corner of the box', minimum=-BIG, maximum=BIG
    )


@dataclass(frozen=True)
class BehaviorSettings:
    """The behaviour that generates data (poem generate, the behaviour node)."""

    kind: str = setting(
        'random',
        "random | noisy-linear (u = Kx + noise) | energy (the expert: the pendulum's swing-up,"
        " a MuJoCo model's LQR) | noisy-energy (the expert's demonstrations: + noise_std noise, a"
        ' slip fraction of random steps) | mixed'
        ' (half the episodes random, half noisy-energy; poem generate only) | zero | sweep (one'
        ' action level per episode, node only)',
        choices=('random', 'noisy-linear', 'energy', 'noisy-energy', 'mixed', 'zero', 'sweep'),
    )
    gain: tuple[float, ...] = setting(
        [-1.2, 0.0, 0.0, -1.1], 'noisy-linear: K (action_dim × state_dim, row-major)',
        minimum=-BIG, maximum=BIG
    )
    noise_std: float = setting(
        0.3,
        'noisy-linear and noisy-energy noise, and random actions where the limits are infinite',
        minimum=0.0,
        maximum=BIG,
    )
    slip: float = setting(
        0.15,
        'noisy-energy: fraction of steps whose action is uniform random instead',
        minimum=0.0,
        maximum=1.0,
    )
    seed: int = setting(0, "the behaviour node's random seed", minimum=0, maximum=SEED_MAX)
    levels: int = setting(
        3, 'sweep: number of action levels from the lower to the upper limit', minimum=1,
        maximum=10**4
    )


@dataclass(frozen=True)
class DataSettings:
    """What poem generate simulates when its options do not say."""

    grid: tuple[int, ...] = setting(
        [50, 50, 3], 'pendulum grid: angles × velocities × actions', minimum=1, maximum=10**4
    )
    episodes: int = setting(80, 'episodes of behaviour data', minimum=1, maximum=10**6)
    steps: int = setting(200, 'steps per episode', minimum=1, maximum=10**6)
    initial_low: tuple[float, ...] = setting(
        [-math.pi, -1.0], 'lower corner of the episode start box', minimum=-BIG, maximum=BIG
    )
    initial_high: tuple[float, ...] = setting(
        [math.pi, 1.0], 'upper corner of the episode start box', minimum=-BIG, maximum=BIG
    )
    seed: int = setting(
        0, 'seed of generated data when poem generate --seed is not given',
        minimum=0, maximum=SEED_MAX
    )
    rate_hz: float = setting(
        0.0,
        'resample logged states to this many per second (the rate the policy acts at: the '
        'latest state at each tick, the command in force, rewards summed over the tick); 0: the '
        'states as logged',
        minimum=0.0,
        maximum=BIG,
    )


@dataclass(frozen=True)
class EvaluateSettings:
    """Ground-truth evaluation (poem evaluate, poem value)."""

    steps: int = setting(
        500, 'pendulum: steps of the return from hanging down', minimum=1, maximum=10**6
    )
    gym_episodes: int = setting(
        20,
        'pendulum and mujoco: episodes averaged (gymnasium seeds 0 … N-1, or seeded starts from'
        ' the start box)',
        minimum=1,
        maximum=10**5,
    )
    gym_steps: int = setting(
        200, 'pendulum and mujoco: steps of an episode', minimum=1, maximum=10**6
    )
    value_grid: int = setting(
        11, 'poem value: points per axis of the state grid', minimum=2, maximum=1000
    )
    value_horizon: int = setting(
        300, 'pendulum: rollout steps of a true value', minimum=1, maximum=10**5
    )


@dataclass(frozen=True)
class GradcheckSettings:
    """
    The policies poem gradcheck draws.

    lqr: diagonal gains; pendulum: a 2-parameter linear actor.
    """

    gain_mean: tuple[float, ...] = setting(
        [-1.2, -1.1], 'mean of the drawn gains', minimum=-BIG, maximum=BIG
    )
    gain_std: tuple[float, ...] = setting(
        [0.3, 0.3], 'standard deviation of the drawn gains', minimum=0.0, maximum=BIG
    )
    policies: int = setting(40, 'policies drawn', minimum=1, maximum=10**5)
    fd_eps: float = setting(
        1.0e-4, 'pendulum: finite-difference step of the true gradient', above=0.0, maximum=1.0
    )
    rollout_steps: int = setting(
        100, 'pendulum: rollout steps of the true gradient', minimum=1, maximum=10**6
    )


GAMMA = 0.98
"""The default discount factor: the top-level ``gamma`` key of a Setup."""


class ReadsSystemSections(Protocol):
    """
    Anything that holds the sections a system reads: a Setup, or :class:`SystemSections`.

    :func:`~poem_ros.envs.systems.make_system` takes one and keeps only these.
    """

    @property
    def system(self) -> SystemSettings:
        """Return the ``system`` section."""

    @property
    def gamma(self) -> float:
        """Return the discount factor."""

    @property
    def initial_state(self) -> InitialStateSettings:
        """Return the ``initial_state`` section (µ0)."""

    @property
    def data(self) -> DataSettings:
        """Return the ``data`` section (the start box of generated episodes)."""

    @property
    def evaluate(self) -> EvaluateSettings:
        """Return the ``evaluate`` section (the ground truth's protocol)."""

    @property
    def gradcheck(self) -> GradcheckSettings:
        """Return the ``gradcheck`` section (the true gradient's protocol)."""


class ReadsGeneration(ReadsSystemSections, Protocol):
    """What the data generators read: a system's sections and the behaviour's."""

    @property
    def behavior(self) -> BehaviorSettings:
        """Return the ``behavior`` section."""


@dataclass(frozen=True)
class SystemSections:
    """
    What a system reads, and nothing more: its own section and how it is started and judged.

    A :class:`~poem_ros.envs.base.System` is built once from these
    (:func:`~poem_ros.envs.systems.make_system`) and answers from them: its score, its
    ground truth, its start box. The defaults are a Setup's.
    """

    system: SystemSettings = field(default_factory=SystemSettings)
    gamma: float = GAMMA
    initial_state: InitialStateSettings = field(default_factory=InitialStateSettings)
    data: DataSettings = field(default_factory=DataSettings)
    evaluate: EvaluateSettings = field(default_factory=EvaluateSettings)
    gradcheck: GradcheckSettings = field(default_factory=GradcheckSettings)

    @classmethod
    def of(cls, reads: ReadsSystemSections) -> SystemSections:
        """Return the sections a system reads, taken from a Setup (or another holder of them)."""
        return cls(reads.system, float(reads.gamma), reads.initial_state, reads.data,
                   reads.evaluate, reads.gradcheck)
