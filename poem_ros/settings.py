"""
Typed settings: one frozen dataclass per config section.

Resolved once from a ROS parameter file.

Every key is a dataclass field with a type, a default, a one-line description and its valid range
or choices (:func:`setting`). :func:`load_setup` merges a file's ``/**: ros__parameters:`` section
(and, for a node, its own section) over the defaults into one :class:`Setup`; an unknown key, a
wrong type, a value out of its range and a duplicate key are :class:`~poem_ros.errors.ConfigError`
s of one line naming the key. The descriptions are what ``poem config show`` prints and what the
nodes can declare as parameter descriptors. This module is the one place a key is known: everything
else reads attributes of a :class:`Setup`.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field, fields
import inspect
import logging
import math
from pathlib import Path
import types
import typing
from typing import Any

from poem_ros.bounded_yaml import load_yaml
from poem_ros.errors import ConfigError
import yaml

__all__ = [
    'Setup',
    'setting',
    'load_setup',
    'setup_from_tree',
    'setup_from_text',
    'dump_config',
    'dump_parameters',
    'annotated_yaml',
    'key_types',
    'flatten',
    'unflatten',
    'packaged_config',
    'key_descriptions',
    'key_bounds',
    'out_of_range',
    'SEED_MAX',
    'ESTIMATORS',
    'OFFLINE_RL',
    'METHODS',
    'SYSTEMS',
    'ConfigError',
]

PI = math.pi

SEED_MAX = 2**32 - 1
"""Seeds are 0 … 2³² - 1: what numpy's generators and torch.manual_seed take whole."""

BIG = 1.0e6
"""
The bound on the magnitude of a physical constant, limit, target, weight or matrix entry.

Far beyond any real system's, small enough that the squares and products of a few stay finite.
"""

SYSTEMS = ('pendulum', 'lqr', 'robot', 'mujoco')
"""Every value of ``system.name``."""

MUJOCO_TASKS = ('inverted-double-pendulum', 'quadratic')
"""Every value of ``system.task`` (envs/mujoco_system.py implements them)."""

STATE_FIELDS = ('position', 'velocity', 'effort')
"""The JointState fields a robot's state may be made of (``system.state_fields``)."""

ESTIMATORS = ('poem', 'nopg', 'semi', 'averager', 'rollout')
"""Estimators behind the one optimiser: POEM's mixture, NOPG's kernels, the mixture with a
semi-gradient, averager POEM (a state-centre value basis over the mixture's local linear
dynamics) and rollout (policy search through rollouts of those dynamics, held to the data's
support: robots with many joints)."""

OFFLINE_RL = ('td3bc', 'iql', 'cql', 'bc')
"""d3rlpy's TD3PlusBC, IQL, CQL (continuous) and BC with their defaults (the optional extra
`baselines`)."""

METHODS = ESTIMATORS + OFFLINE_RL
"""Every value of the config's ``method`` (and of ``poem fit --method`` / ``poem compare
--methods``)."""

INTEGRALS = (
    'mc',
    'crn',
    'gauss-hermite-2',
    'gauss-hermite-3',
    'gauss-hermite-5',
    'unscented',
    'sobol-32',
    'sobol-64',
    'sobol-128',
    'rqmc-64',
    'rqmc-128',
    'taylor',
    'projected',
    'projected-gauss-hermite-3',
)
"""Every value of ``transition.integral`` (core/transition.py implements them)."""

RETIRED = {
    'optimizer.seed': (
        'it was read by nothing; the fit is seeded by poem fit --seed or learner.seed'
    )
}
"""Keys older files (and run directories' config.yaml) may hold: dropped on load with a warning."""

_log = logging.getLogger(__name__)


def setting(
    default: Any,
    doc: str,
    *,
    choices: tuple[Any, ...] | None = None,
    minimum: float | None = None,
    above: float | None = None,
    maximum: float | None = None,
    below: float | None = None,
) -> Any:
    """
    Return a dataclass field with a default.

    A one-line description and its valid choices or range.

    ``minimum``/``maximum`` are inclusive bounds, ``above``/``below`` exclusive ones; for a list
    they apply to every item. Lists are stored as tuples so a Setup is immutable.
    """
    meta = {
        'help': doc,
        'choices': choices,
        'minimum': minimum,
        'above': above,
        'maximum': maximum,
        'below': below,
    }
    if isinstance(default, list):
        default = tuple(default)
    return field(default=default, metadata=meta)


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
        'mujoco: the MJCF file (or a URDF MuJoCo reads); empty with task inverted-double-pendulum:'
        " gymnasium's own file",
    )
    task: str = setting(
        'inverted-double-pendulum',
        "mujoco: reward, termination and starts: inverted-double-pendulum (gymnasium's"
        ' InvertedDoublePendulum-v5) or quadratic (the reward_* keys, never terminates)',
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
        [PI, 0.0], 'fixed: one or more states, concatenated', minimum=-BIG, maximum=BIG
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
        [-PI, -1.0], 'lower corner of the episode start box', minimum=-BIG, maximum=BIG
    )
    initial_high: tuple[float, ...] = setting(
        [PI, 1.0], 'upper corner of the episode start box', minimum=-BIG, maximum=BIG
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
class MixtureSettings:
    """The joint Gaussian mixture over (φ(s), a, r, q, φ(s′)) and its EM."""

    components: tuple[int, ...] = setting(
        [100], 'k, or a list of k to choose from by BIC (or the DP truncation)', minimum=1,
        maximum=10**4
    )
    select_k: str = setting(
        'bic',
        'bic: the lowest BIC of the components list; dp: a Dirichlet process truncated at '
        "the list's largest k",
        choices=('bic', 'dp'),
    )
    covariance: str = setting(
        'block',
        'block: s′ uncorrelated with (s, a) within a component (the thesis); full',
        choices=('block', 'full'),
    )
    representation: str = setting(
        'auto',
        "auto/angle: the system's angles as (cos, sin); raw: states as logged",
        choices=('auto', 'raw', 'angle'),
    )
    ridge: float = setting(
        1.0e-6, "EM's covariance ridge (standardised units)", minimum=0.0, maximum=1000.0
    )
    tol: float = setting(
        1.0e-5, 'EM stops when the mean log-likelihood gains less', above=0.0, maximum=1.0
    )
    max_iter: int = setting(300, 'EM iterations at most', minimum=1, maximum=10**5)
    kmeans_init: int = setting(
        1, "k-means restarts of EM's initialisation", minimum=1, maximum=1000
    )
    action_floor: float | str = setting(
        'auto',
        'std floor of the action columns: auto (the quantisation scale of '
        'discrete actions), off, or a number',
        choices=('auto', 'off'),
        minimum=0.0,
        maximum=BIG,
    )
    dequantize: bool = setting(
        True, 'spread discrete logged actions uniformly over their bins before fitting'
    )
    reward_experts: str = setting(
        'linear',
        "linear: GMR's Σ^{x,r} slopes; state: r on φ(s) only; constant: component mean rewards",
        choices=('linear', 'state', 'constant'),
    )
    shard_rows: int = setting(
        0,
        "EM's E-step in shards of this many rows (the M-step on their summed statistics, "
        'the same mixture); 0: all rows at once, fastest while they fit in memory',
        minimum=0,
        maximum=10**9,
    )
    engine: str = setting(
        'local',
        "where EM's shards run: local (this process) or ray (Ray workers, "
        'poem_ros[scale]; a running cluster from RAY_ADDRESS)',
        choices=('local', 'ray'),
    )
    workers: int = setting(
        0, 'ray: CPUs for the shards when Ray starts here (0: every core)', minimum=0, maximum=4096
    )


@dataclass(frozen=True)
class QValueSettings:
    """The q column of the mixture (a return estimate per transition)."""

    kind: str = setting(
        'auto',
        'montecarlo returns-to-go, fitted evaluation, or auto (fitted for one-step data)',
        choices=('auto', 'montecarlo', 'fitted'),
    )
    iterations: int = setting(30, 'iterations of fitted evaluation', minimum=1, maximum=10**5)


@dataclass(frozen=True)
class TransitionSettings:
    """The transition integral E[ε_θ(s′)] behind P."""

    integral: str = setting(
        'unscented',
        'the rule: mc, crn, gauss-hermite-N, unscented, sobol-N, rqmc-N, taylor, projected[-RULE]',
        choices=INTEGRALS,
    )
    samples: int = setting(2000, 'mc/crn draws per component', minimum=1, maximum=10**6)
    support: int = setting(
        2000,
        'support states of the projected integral (a subsample of the logged states)',
        minimum=1,
        maximum=10**6,
    )


@dataclass(frozen=True)
class NopgSettings:
    """NOPG's kernel model (method nopg)."""

    state_bandwidth_factor: float = setting(
        1.0, 'state bandwidths × this after cross-validation', above=0.0, maximum=BIG
    )
    action_bandwidth_factor: float = setting(
        50.0, 'action bandwidths × this after cross-validation', above=0.0, maximum=BIG
    )
    cv_bandwidths: int = setting(
        30, 'candidate bandwidths cross-validated', minimum=2, maximum=1000
    )
    cv_folds: int = setting(5, 'cross-validation folds', minimum=2, maximum=100)
    cv_max_samples: int = setting(
        2000, 'transitions used for cross-validation at most', minimum=2, maximum=10**6
    )
    sparse_k: int = setting(
        0, 'keep the k largest entries of each row of P (0: dense P and LU)', minimum=0,
        maximum=10**5
    )
    chunk: int = setting(1024, 'rows of P built at once', minimum=1, maximum=10**6)


@dataclass(frozen=True)
class AveragerSettings:
    """
    Averager POEM (method averager, docs/method.md §11).

    Every 'auto' is a rule from the data, printed by poem fit.
    """

    components: tuple[int, ...] = setting(
        [10, 20, 40, 80],
        'k_g candidates of the full-covariance dynamics mixture, '
        'chosen by held-out one-step prediction error of f̂',
        minimum=1,
        maximum=10**4,
    )
    holdout_fraction: float = setting(
        0.2, 'episodes (grid: transitions) held out to choose k_g', above=0.0, below=1.0
    )
    centres: int = setting(
        800, 'K: k-means centres of the logged states at most (and n/2 at most)', minimum=2,
        maximum=10**5
    )
    neighbours: int = setting(
        8, 'm: nearest centres a state is averaged over', minimum=1, maximum=1000
    )
    bandwidth: float = setting(
        0.5, 'h = this × the median distance from a centre to its nearest other centre', above=0.0,
        maximum=1000.0
    )
    tau: float | str = setting(
        'auto',
        "the unknown state's threshold in units of h: auto (the median logged state "
        'leaks unknown_leak of its weight to the unknown state) or a number',
        choices=('auto',),
        minimum=0.0,
        maximum=1000.0,
    )
    unknown_leak: float = setting(
        0.01,
        "tau auto: the median logged state's weight on the unknown state",
        above=0.0,
        below=0.5,
    )
    steps: int | str = setting(
        'auto',
        'H, model steps per backup: auto (reach_spacings × centre spacing / how far '
        'the action moves one step) or a number',
        choices=('auto',),
        minimum=1,
        maximum=1000,
    )
    reach_spacings: float = setting(
        1.0, 'H auto: centre spacings the extreme actions of one backup move apart', above=0.0,
        maximum=1000.0
    )
    max_steps: int = setting(8, 'H auto: at most this many steps', minimum=1, maximum=1000)
    input_guard: str = setting(
        'auto',
        'a model step from an (s, a) far from every logged (s, a) ends in the unknown '
        'state too (its own centres and h; τ by input_leak): always, never, or auto (where '
        "the data's action variety is below variety_floor: demonstrations)",
        choices=('auto', 'always', 'never'),
    )
    input_leak: float = setting(
        0.001,
        "input guard: the median logged (s, a)'s weight on the unknown state",
        above=0.0,
        below=0.5,
    )
    variety_floor: float = setting(
        0.7,
        'input_guard auto: action variety (median std of the logged actions of a '
        "state's 16 nearest logged states, over a uniform action's std) below which the "
        'guard is on',
        minimum=0.0,
        maximum=100.0,
    )
    finish: str = setting(
        'auto',
        'optimizer.iterations of the exact gradient after the distillation: always, never, '
        'or auto (not where the input guard is on: on narrow data the gradient exploits the model '
        'more than it refines the actor)',
        choices=('auto', 'always', 'never'),
    )
    action_levels: int = setting(
        17,
        'value iteration: candidate actions per centre (one action: evenly spaced '
        'levels; more: a Sobol set plus nearby logged actions)',
        minimum=2,
        maximum=10**4,
    )
    distil_steps: int = setting(
        6000,
        "regression steps distilling value iteration's greedy actions into the actor "
        '(0: no initialisation)',
        minimum=0,
        maximum=10**7,
    )
    distil_lr: float = setting(
        0.003, 'Adam learning rate of the distillation', above=0.0, maximum=10.0
    )


@dataclass(frozen=True)
class RolloutSettings:
    """
    Policy search through model rollouts (method rollout): robots with many joints.

    The mixture's local linear dynamics, a quadratic reward fitted to the logged rewards, a trust
    region on the mixture's input density; the actor starts from an LQR on the learned model.
    """

    components: tuple[int, ...] = setting(
        [1, 3, 10, 30],
        'k_g candidates of the full-covariance dynamics mixture, chosen by held-out one-step'
        ' prediction error of f̂ (1: one global linear model)',
        minimum=1,
        maximum=10**4,
    )
    holdout_fraction: float = setting(
        0.2, 'episodes (one episode: transitions) held out to choose k_g', above=0.0, below=1.0
    )
    horizon: int | str = setting(
        'auto',
        'T, model steps of a rollout: auto (the median logged episode length, at most'
        ' max_horizon) or a number',
        choices=('auto',),
        minimum=1,
        maximum=10**5,
    )
    max_horizon: int = setting(
        200, 'horizon auto: at most this many steps', minimum=1, maximum=10**5
    )
    starts: int = setting(
        64, 'µ0 states a rollout starts from (a seeded subset)', minimum=1, maximum=10**5
    )
    support_quantile: float = setting(
        0.01,
        "trust region: the quantile of the logged inputs' log-density below which a model step"
        ' counts as unsupported',
        above=0.0,
        below=0.5,
    )
    support_width: float = setting(
        1.0, 'trust region: nats below the floor over which a step becomes unsupported',
        above=0.0,
        maximum=BIG,
    )
    reward_ridge: float = setting(
        1e-8, 'ridge of the quadratic reward regression (times the row count)', minimum=0.0,
        maximum=BIG
    )
    reward_focus: float = setting(
        3.0,
        'weight exp(−focus · reward rank) of each logged transition in the reward regression'
        ' (0: all alike; larger fits r̂ closest where rewards are high)',
        minimum=0.0,
        maximum=1000.0,
    )
    lqr_starts: int = setting(
        4,
        'lqr start: rest states searched from this many of the best logged transitions; the'
        ' LQR of highest Ĵ is kept',
        minimum=1,
        maximum=1000,
    )
    kinematics: str = setting(
        'auto',
        'auto: where the state is positions then velocities, positions move by the trapezoid of'
        ' the velocities over system.dt and the mixture predicts the velocities only; off: the'
        ' mixture predicts everything',
        choices=('auto', 'off'),
    )
    start: str = setting(
        'lqr',
        'the initial actor: lqr (a discounted LQR on the learned model linearised at the'
        " reward's peak) or zero (the configured initialisation)",
        choices=('lqr', 'zero'),
    )


@dataclass(frozen=True)
class BaselineSettings:
    """d3rlpy's offline RL baselines (method td3bc, iql, cql, bc)."""

    steps: int = setting(15000, 'gradient steps', minimum=1, maximum=10**7)
    steps_per_epoch: int = setting(
        1000, 'gradient steps between two metrics rows', minimum=1, maximum=10**7
    )


@dataclass(frozen=True)
class GuardSettings:
    """
    What keeps the optimiser from exploiting the model.

    held-out selection, ensemble, density penalty.
    """

    holdout_fraction: float = setting(
        0.2, 'episodes held out to select the iterate (0: keep the last)', minimum=0.0, below=0.9
    )
    eval_every: int = setting(
        25, 'iterations between held-out evaluations', minimum=1, maximum=10**7
    )
    ensemble: int = setting(
        1, 'mixtures fitted (from their own seeds or resamples)', minimum=1, maximum=100
    )
    ensemble_data: str = setting(
        'seeds',
        'seeds: every member fits all the data from its own seed; bootstrap: its '
        'own resample of the episodes',
        choices=('seeds', 'bootstrap'),
    )
    pessimism: float = setting(
        0.0, 'objective mean − pessimism · spread over the ensemble', minimum=0.0, maximum=1000.0
    )
    density_weight: float = setting(
        0.0, 'weight of the penalty on actions the data does not support', minimum=0.0, maximum=BIG
    )
    density_quantile: float = setting(
        0.05, 'log-density quantile of the data below which the penalty acts', above=0.0, below=1.0
    )


@dataclass(frozen=True)
class PolicySettings:
    """The actor that is learned and deployed."""

    kind: str = setting('mlp', 'mlp or linear', choices=('mlp', 'linear'))
    hidden: tuple[int, ...] = setting([50], 'mlp: hidden layer widths', minimum=1, maximum=10**4)
    activation: str = setting('relu', 'mlp: activation', choices=('relu', 'tanh'))
    gain_structure: str = setting(
        'diagonal', 'linear: diagonal or full gain', choices=('diagonal', 'full')
    )
    init_gain: tuple[float, ...] = setting(
        [], 'linear: initial gain (row-major); empty: behavior.gain when it fits, else zeros',
        minimum=-BIG, maximum=BIG
    )
    offset: bool = setting(
        False,
        'linear: learn a constant command too (u = K s + b), which a target away from the'
        ' origin or gravity needs',
    )


@dataclass(frozen=True)
class OptimizerSettings:
    """Adam on the model's objective."""

    lr: float = setting(0.003, 'Adam learning rate', above=0.0, maximum=10.0)
    iterations: int = setting(600, 'gradient steps', minimum=1, maximum=10**7)
    checkpoint_every: int = setting(
        50, 'iterations between checkpoints in RUN.partial', minimum=1, maximum=10**7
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


@dataclass(frozen=True)
class TopicSettings:
    """
    Topic names (relative to the namespace unless absolute), joint mapping.

    Reward of bags without one.
    """

    namespace: str = setting(
        '',
        "namespace of the topics, relative to a node's own unless absolute (empty: "
        '<system.name>; offline, for bags: /<system.name>)',
    )
    joint_states: str = setting('joint_states', 'sensor_msgs/JointState topic')
    commands: str = setting(
        'effort_controller/commands', 'the command topic (its type: command_type)'
    )
    command_type: str = setting(
        'multiarray',
        "commands as std_msgs/Float64MultiArray (ros2_control's "
        'forward_command_controller) or trajectory_msgs/JointTrajectory (a '
        'joint_trajectory_controller: one point, the effort per joint, time_from_start '
        'system.dt); bags of either type are read whatever this says',
        choices=('multiarray', 'trajectory'),
    )
    reward: str = setting('reward', 'std_msgs/Float64 reward topic')
    episode: str = setting('episode', 'episode boundary topic')
    joints: tuple[str, ...] = setting(
        [], 'joint names in state order (empty: the system default; robot: system.joints)'
    )
    reward_function: str = setting(
        'auto',
        "reward of a bag without a reward topic: auto (the system's; robot: its "
        'quadratic to system.reward_target), pendulum, quadratic (-(xᵀQx + uᵀRu))',
        choices=('auto', 'pendulum', 'quadratic'),
    )
    action_source: str = setting(
        'auto',
        'the logged actions: commands (the commands topic, held until the next), '
        'effort (joint_states effort: a sim that reports what it applied), or auto (effort '
        'where it equals the clipped commands, else the commands: measured effort is not '
        'an action)',
        choices=('auto', 'commands', 'effort'),
    )
    state_qos: str = setting(
        'reliable',
        'what every subscriber of joint_states asks for: reliable (lossless from a '
        'reliable publisher such as the sim; gets nothing from a best-effort one) or best_effort '
        "(sensor data: gets both, the driver's usual choice, may drop under load)",
        choices=('reliable', 'best_effort'),
    )
    joint_max_age: float = setting(
        0.1,
        'a state is made of the latest value of every joint (drivers publish '
        'joints on several messages); each must be at most this old (s, header stamps)',
        above=0.0,
        maximum=3600.0,
    )


@dataclass(frozen=True)
class SimSettings:
    """The sim node."""

    mode: str = setting(
        'realtime',
        'realtime: step on a 1/dt timer; lockstep: step when a command arrives',
        choices=('realtime', 'lockstep'),
    )
    clock: str = setting(
        'wall', 'the timer clock: wall (steady) or ros (follows /clock)', choices=('wall', 'ros')
    )
    publish_clock: bool = setting(False, 'publish sim time on /clock')
    episodes: int = setting(0, 'episodes to run (0: unlimited)', minimum=0, maximum=10**9)
    seed: int = setting(0, 'seed of the start states', minimum=0, maximum=SEED_MAX)
    lockstep_timeout: float = setting(
        1.0, 'lockstep: seconds to wait for a command before stepping with zero', above=0.0,
        maximum=3600.0
    )
    min_subscribers: int = setting(
        1, 'subscribers of joint_states awaited before the first episode', minimum=0, maximum=1000
    )
    status_subscribers: int = setting(
        0,
        'subscribers of ~/status awaited before the first episode (the demo waits for its '
        'watcher), so a short run cannot end before its final counts have a reader',
        minimum=0,
        maximum=1000,
    )
    start_timeout: float = setting(
        0.0, 'seconds to wait for them (0: forever)', minimum=0.0, maximum=86400.0
    )
    terminate_above: float = setting(
        0.0, 'terminate an episode when |state| exceeds this (0: never)', minimum=0.0, maximum=BIG
    )
    transition_log: str = setting(
        '', 'write every transition to this .npz at the end (empty: none)'
    )
    pace_by: str = setting(
        '',
        "lockstep: a recorder's status topic (/recorder/status); the sim keeps within "
        'max_unrecorded messages of what it has written and finishes only once it holds every '
        'message (empty: run free)',
    )
    max_unrecorded: int = setting(
        500,
        "pace_by: messages a topic may run ahead of the recorder (below the sim's "
        "publisher depth, 1000, and the recorder's recorder.queue_depth)",
        minimum=1,
        maximum=999,
    )
    pace_timeout: float = setting(
        60.0,
        'pace_by: seconds without the recorder writing more before the sim stops with status 1',
        above=0.0,
        maximum=86400.0,
    )


@dataclass(frozen=True)
class RecorderSettings:
    """The recorder node."""

    out: str = setting('bags', 'directory of the bags (bag_NNNN)')
    storage: str = setting('mcap', 'rosbag2 storage', choices=('mcap', 'sqlite3'))
    compression: str = setting(
        'none', 'zstd compression mode', choices=('none', 'file', 'message', 'storage')
    )
    split_size_mb: float = setting(
        0.0, 'start a new bag at the next episode end past this size (0: never)', minimum=0.0,
        maximum=10**7
    )
    split_duration_s: float = setting(
        600.0,
        'start a new bag at the next episode end past this duration (0: never); '
        'bounds what one damaged file holds',
        minimum=0.0,
        maximum=7 * 86400.0,
    )
    queue_depth: int = setting(1000, 'subscription queue depth', minimum=1, maximum=10**6)
    report_every_s: float = setting(
        10.0, 'seconds between status lines', above=0.0, maximum=86400.0
    )
    status_every_s: float = setting(
        0.1,
        'seconds between ~/status messages (written counts per topic, bags closed)',
        above=0.0,
        maximum=3600.0,
    )
    flush_every_s: float = setting(
        1.0,
        'seconds between flushes of whole chunks to disk (what a SIGKILL can lose; '
        'poem bag recover salvages the rest)',
        above=0.0,
        maximum=3600.0,
    )
    log_time: str = setting(
        'source',
        "a message's bag time: source (publisher's stamp) or received",
        choices=('source', 'received'),
    )


@dataclass(frozen=True)
class LearnerSettings:
    """The learner node."""

    bags: tuple[str, ...] = setting([], 'bags fitted at start (and on ~/learn)')
    bag_dir: str = setting('', 'on ~/learn, also every finished bag under this directory')
    out_dir: str = setting('runs', 'directory of the run directories (run_NNNN)')
    seed: int = setting(0, 'seed of every fit', minimum=0, maximum=SEED_MAX)
    learn_on_start: bool = setting(True, 'fit learner.bags as soon as the node starts')
    signing_key: str = setting(
        '',
        'file holding the secret key (at least 16 bytes) that signs every run summary.json '
        '(HMAC-SHA256 of its file hashes, its config hash and its name); keep it outside '
        'policy_server.actor_dir, readable by the learner alone (empty: runs are not signed)',
    )


@dataclass(frozen=True)
class PolicyServerSettings:
    """The policy-server node."""

    actor: str = setting(
        '',
        "a run (or its actor.pt2) served from the start, rebuilt from the run's actor.state.pt "
        '(empty: wait for one on policy_topic)',
    )
    policy_topic: str = setting(
        'learner/policy',
        'std_msgs/String topic announcing a new actor.pt2 (relative: under '
        "the node's namespace, where a learner named learner announces)",
    )
    actor_dir: str = setting(
        '', 'announced actors are loaded only from inside this directory (empty: learner.out_dir)'
    )
    trusted_key: str = setting(
        '',
        "file holding learner.signing_key's key: serve only runs whose summary.json signature "
        'verifies with it (empty: any run inside actor_dir whose files match their hashes; '
        'said once at start)',
    )
    max_chatter: float = setting(
        0.3,
        'refuse an actor that goes back and forth across its action range on more than this '
        'fraction of the short lines (a quarter of the box, along one state axis) through the '
        'logged states its run keeps (learned actors measured: at most 0.09; a comb of hostile '
        'weights that a grid-only gate passes: 1.0)',
        minimum=0.0,
        maximum=1.0,
    )
    stale_after: float = setting(
        0.5, 'seconds without a usable state before zero effort is commanded', above=0.0,
        maximum=3600.0
    )
    max_age: float = setting(
        1.0,
        'do not answer a state sent longer ago than this by its DDS source timestamp (a '
        "backlog; one host's clock: 0 turns it off across unsynchronised hosts)",
        minimum=0.0,
        maximum=3600.0,
    )
    max_saturated: float = setting(
        0.95,
        'refuse an actor at its torque limit on more than this fraction of its commands'
        ' (each actuator at each state of a grid over the state box; learned pendulum actors:'
        ' 0.73 ... 0.79)',
        minimum=0.0,
        maximum=1.0,
    )
    report_every_s: float = setting(
        5.0, 'seconds between status lines', above=0.0, maximum=86400.0
    )
    explore_std: float = setting(
        0.0,
        'exploration: N(0, explore_std²) added to every action before the limits '
        '(0: the actor as learned; poem demo --rounds explores with it)',
        minimum=0.0,
        maximum=BIG,
    )
    seed: int = setting(0, 'seed of the exploration noise', minimum=0, maximum=SEED_MAX)
    autostart: bool = setting(
        True,
        'configure and activate at start (ros2 run without a lifecycle manager); false: '
        'wait for the lifecycle transitions (configure loads and checks the actor, activate '
        'starts commands, deactivate sends safe_command once, then nothing)',
    )
    safe_command: str = setting(
        'zero',
        'what deactivate commands once: zero (effort off) or hold (the latest measured '
        'positions: for position-commanded joints, one action per joint)',
        choices=('zero', 'hold'),
    )
    slow_ms: float = setting(
        5.0,
        '/diagnostics says WARN when the p99 time from a state to its command exceeds this (ms)',
        above=0.0,
        maximum=10**5,
    )
    rate_hz: float = setting(
        0.0,
        'commands per second, each on the latest fresh state (a driver may publish states '
        'faster than the policy should act); 0: one command per state (what a lock-step sim '
        'needs)',
        minimum=0.0,
        maximum=10**5,
    )


@dataclass(frozen=True)
class TeleopSettings:
    """
    The teleop node: a person's gamepad (sensor_msgs/Joy) as commands.

    For demonstrations the recorder logs.
    """

    joy_topic: str = setting(
        'joy', "sensor_msgs/Joy topic (relative: under the node's namespace)"
    )
    axes: tuple[int, ...] = setting(
        [1], 'the Joy axis of each action, in command order', minimum=0, maximum=1000
    )
    scale: tuple[float, ...] = setting(
        [1.0],
        "each axis's reach: the fraction of the action's half-range at a full "
        'deflection (one per action, or one for all)',
        minimum=0.0,
        maximum=1.0,
    )
    deadman_button: int = setting(
        4, 'the button that must be held for any command other than zero (-1: none)', minimum=-1,
        maximum=1000
    )
    joy_timeout: float = setting(
        0.5, 'seconds without a Joy message before the command is zero (a dropped pad)', above=0.0,
        maximum=3600.0
    )


@dataclass(frozen=True)
class Setup:
    """
    Every setting of one task, resolved and checked once.

    What `poem`, the pipeline and the nodes read.
    """

    system: SystemSettings = field(default_factory=SystemSettings)
    gamma: float = setting(0.98, 'discount factor', minimum=0.0, below=1.0)
    method: str = setting(
        'poem',
        'poem: the mixture and its exact gradient; nopg: kernels; semi: the mixture critic '
        'with the semi-gradient; averager: averager POEM; rollout: policy search through model '
        'rollouts (robots with many joints); td3bc, iql, cql, bc: d3rlpy '
        'baselines',
        choices=METHODS,
    )
    initial_state: InitialStateSettings = field(default_factory=InitialStateSettings)
    behavior: BehaviorSettings = field(default_factory=BehaviorSettings)
    data: DataSettings = field(default_factory=DataSettings)
    mixture: MixtureSettings = field(default_factory=MixtureSettings)
    qvalue: QValueSettings = field(default_factory=QValueSettings)
    transition: TransitionSettings = field(default_factory=TransitionSettings)
    nopg: NopgSettings = field(default_factory=NopgSettings)
    averager: AveragerSettings = field(default_factory=AveragerSettings)
    rollout: RolloutSettings = field(default_factory=RolloutSettings)
    baselines: BaselineSettings = field(default_factory=BaselineSettings)
    guard: GuardSettings = field(default_factory=GuardSettings)
    policy: PolicySettings = field(default_factory=PolicySettings)
    optimizer: OptimizerSettings = field(default_factory=OptimizerSettings)
    evaluate: EvaluateSettings = field(default_factory=EvaluateSettings)
    gradcheck: GradcheckSettings = field(default_factory=GradcheckSettings)
    topics: TopicSettings = field(default_factory=TopicSettings)
    sim: SimSettings = field(default_factory=SimSettings)
    recorder: RecorderSettings = field(default_factory=RecorderSettings)
    learner: LearnerSettings = field(default_factory=LearnerSettings)
    policy_server: PolicyServerSettings = field(default_factory=PolicyServerSettings)
    teleop: TeleopSettings = field(default_factory=TeleopSettings)

    def to_tree(self) -> dict[str, Any]:
        """
        Return the nested dict of every key (lists as lists), in section order.

        What config.yaml holds.
        """
        return _tree_of(self)

    def override(self, tree: dict[str, Any]) -> Setup:
        """
        Return a new Setup with a (partial) nested tree of keys merged over this one.

        Checked as a file is.
        """
        return setup_from_tree(_merge_trees(self.to_tree(), tree))

    @property
    def offline_rl(self) -> bool:
        """Whether the method is a d3rlpy baseline (no model, no Ĵ)."""
        return self.method in OFFLINE_RL

    @property
    def gradient_steps(self) -> int:
        """
        Gradient steps a fit runs.

        baselines.steps for a d3rlpy baseline, else optimizer.iterations.
        """
        return self.baselines.steps if self.offline_rl else self.optimizer.iterations


def _is_section(tp: Any) -> bool:
    """Whether a field type is a settings dataclass (a section) rather than a value."""
    return isinstance(tp, type) and dataclasses.is_dataclass(tp)


_HINTS: dict[type, dict[str, Any]] = {}


def _hints(cls: type) -> dict[str, Any]:
    """Return the resolved field types of a settings class (cached)."""
    if cls not in _HINTS:
        _HINTS[cls] = typing.get_type_hints(cls)
    return _HINTS[cls]


def _tree_of(obj: Any) -> dict[str, Any]:
    """Return a settings object as a nested dict, tuples as lists."""
    out: dict[str, Any] = {}
    for f in fields(obj):
        value = getattr(obj, f.name)
        if dataclasses.is_dataclass(value):
            out[f.name] = _tree_of(value)
        else:
            out[f.name] = list(value) if isinstance(value, tuple) else value
    return out


def _merge_trees(base: dict[str, Any], over: dict[str, Any]) -> dict[str, Any]:
    """``over`` merged into a copy of ``base``, key by key (sections recursively)."""
    out = dict(base)
    for key, value in over.items():
        if isinstance(value, dict) and isinstance(out.get(key), dict):
            out[key] = _merge_trees(out[key], value)
        else:
            out[key] = value
    return out


def _coerce_scalar(name: str, tp: Any, value: Any) -> Any:
    """
    Return a YAML scalar as the field's type, or a ConfigError naming the key.

    An integer is accepted for a number (ROS parameters are stricter: write 2.0 in a file a node
    reads).
    """
    if tp is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"config key '{name}' must be true or false, got {value!r}")
        return value
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(f"config key '{name}' must be a number, got {value!r}")
        return float(value)
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"config key '{name}' must be an integer, got {value!r}")
        return value
    if tp is str:
        if not isinstance(value, str):
            raise ConfigError(f"config key '{name}' must be a string, got {value!r}")
        return value
    raise TypeError(f'settings field {name} has an unsupported type {tp!r}')


def _coerce(name: str, tp: Any, value: Any) -> Any:
    """Return a value as the field's type: scalars, tuples of scalars, or ``float | str``."""
    origin = typing.get_origin(tp)
    if origin is tuple:
        item = typing.get_args(tp)[0]
        if name == 'mixture.components' and isinstance(value, int) and not isinstance(value, bool):
            value = [value]
        if not isinstance(value, (list, tuple)):
            raise ConfigError(f"config key '{name}' must be a list, got {value!r}")
        try:
            return tuple(_coerce_scalar(name, item, v) for v in value)
        except ConfigError:
            what = {float: 'numbers', int: 'integers', str: 'strings', bool: 'booleans'}[item]
            raise ConfigError(
                f"config key '{name}' must be a list of {what}, got {value!r}"
            ) from None
    if origin in (typing.Union, types.UnionType):
        if isinstance(value, str):
            return value
        return _coerce_scalar(name, float, value)
    return _coerce_scalar(name, tp, value)


def _bound_text(bound: float) -> str:
    """Return a bound as written: an integer whole (2³² - 1 is 4294967295), a float by %g."""
    return str(bound) if isinstance(bound, int) else f'{bound:g}'


_BOUNDS = (
    ('minimum', lambda x, b: x >= b, 'at least'),
    ('above', lambda x, b: x > b, 'above'),
    ('maximum', lambda x, b: x <= b, 'at most'),
    ('below', lambda x, b: x < b, 'below'),
)
"""Each bound of :func:`setting`: its name, the test a value must pass, the word that says it."""


def out_of_range(value: float, bounds: typing.Mapping[str, Any]) -> str | None:
    """
    Return why a number breaks its bounds ('must be at most 10, got 20.0'), or None.

    ``bounds`` holds minimum/above/maximum/below as :func:`setting` takes them (a field's
    metadata, or :func:`key_bounds`); a float must also be finite.
    """
    shown = repr(value)
    if len(shown) > 40:  # a 400-digit integer
        shown = f'{shown[:12]}… ({len(shown)} digits)'
    if isinstance(value, float) and not math.isfinite(value):
        return f'must be finite, got {shown}'
    for bound, ok, word in _BOUNDS:
        b = bounds.get(bound)
        if b is not None and not ok(value, b):
            return f'must be {word} {_bound_text(b)}, got {shown}'
    return None


def _check_range(name: str, f: dataclasses.Field, value: Any) -> None:
    """Return the field's choices and bounds, item by item for a list."""
    meta = f.metadata
    items = value if isinstance(value, tuple) else (value,)
    for v in items:
        if isinstance(v, str):
            if meta.get('choices') is not None and v not in meta['choices']:
                raise ConfigError(
                    f"config key '{name}' must be one of {', '.join(map(str, meta['choices']))}, "
                    f'got {v!r}'
                )
            continue
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            continue
        problem = out_of_range(v, meta)
        if problem:
            raise ConfigError(f"config key '{name}' {problem}")


def _build(cls: type, tree: dict[str, Any], path: str) -> Any:
    """One settings object from a (partial) tree; unknown keys raise with the valid ones named."""
    hints = _hints(cls)
    names = {f.name: f for f in fields(cls)}
    for key in tree:
        if key not in names:
            where = path.rstrip('.') or 'top level'
            raise ConfigError(
                f"unknown config key '{path}{key}' ({where} takes: {', '.join(sorted(names))})"
            )
    values: dict[str, Any] = {}
    for key, value in tree.items():
        f, tp, name = names[key], hints[key], f'{path}{key}'
        if _is_section(tp):
            if not isinstance(value, dict):
                raise ConfigError(f"config key '{name}' must be a mapping")
            values[key] = _build(tp, value, name + '.')
        else:
            values[key] = _coerce(name, tp, value)
            _check_range(name, f, values[key])
    return cls(**values)


def _drop_retired(tree: dict[str, Any]) -> dict[str, Any]:
    """Return the tree without retired keys, each one warned about once."""
    flat = flatten(tree)
    for key, why in RETIRED.items():
        if key in flat:
            _log.warning('config key %s is retired and ignored: %s', key, why)
            del flat[key]
    return unflatten(flat)


def setup_from_tree(tree: dict[str, Any] | None) -> Setup:
    """Return a full, checked Setup from a (partial) nested tree, e.g. a node's ROS parameters."""
    setup = _build(Setup, _drop_retired(tree or {}), '')
    _check(setup)
    return setup


def _parameters_of(doc: dict[str, Any], node: str | None) -> dict[str, Any]:
    """
    Return the ``ros__parameters`` that apply to ``node``.

    The ``/**`` section, then the node's own.
    """
    params: dict[str, Any] = {}
    for section in ('/**', node):
        if section is None or section not in doc:
            continue
        body = doc[section]
        if not isinstance(body, dict) or 'ros__parameters' not in body:
            raise ConfigError(f"section '{section}' has no ros__parameters")
        tree = body['ros__parameters'] or {}
        if not isinstance(tree, dict):
            raise ConfigError(
                f"section '{section}': ros__parameters must be a mapping of keys, got"
                f' {type(tree).__name__}'
            )
        params.update(flatten(tree))
    return unflatten(params)


def setup_from_text(text: str | bytes, source: str = 'config', node: str | None = None,
                    overrides: dict[str, Any] | None = None) -> Setup:
    """
    Return a Setup from the text (or bytes) of a ROS parameter file.

    ``source`` names it in errors. The YAML is read by :func:`~poem_ros.bounded_yaml.load_yaml`:
    no aliases, no deep nesting, UTF-8 only.
    """
    doc = load_yaml(text, f'config file {source}') or {}
    if not isinstance(doc, dict):
        raise ConfigError(
            f'config file {source} must be a mapping of node names to ros__parameters'
        )
    if '/**' not in doc and (node is None or node not in doc):
        raise ConfigError(f"config file {source} has no '/**: ros__parameters:' section")
    tree = _parameters_of(doc, node)
    if overrides:
        tree = _merge_trees(tree, overrides)
    return setup_from_tree(tree)


def load_setup(path: str | Path | None = None, node: str | None = None,
               overrides: dict[str, Any] | None = None) -> Setup:
    """
    Read a parameter file (or none: the defaults).

    Merge ``overrides`` over it and check it once.
    """
    if path is None:
        return setup_from_tree(overrides or {})
    p = Path(path)
    if not p.is_file():
        raise ConfigError(f'config file not found: {p}')
    try:
        data = p.read_bytes()
    except OSError as exc:
        raise ConfigError(f'cannot read config file {p}: {exc.strerror}') from None
    return setup_from_text(data, str(p), node, overrides)


def _dims(sysc: SystemSettings) -> tuple[int, int]:
    """(state_dim, action_dim) a system's settings imply."""
    if sysc.name == 'pendulum':
        return 2, 1
    if sysc.name == 'robot':
        return len(sysc.joints) * len(sysc.state_fields), len(sysc.action_low)
    return sysc.state_dim, sysc.action_dim


def _check_robot(s: Setup) -> None:
    """Check that a robot's joints, fields, limits and reward vectors agree."""
    r = s.system
    if not r.joints:
        raise ConfigError(
            'system robot needs system.joints: the joint names of the state, as JointState names'
            ' them'
        )
    for key in ('joints', 'state_fields', 'angle_joints'):
        values = getattr(r, key)
        if len(set(values)) != len(values):
            raise ConfigError(f'system.{key} names an entry twice: {list(values)}')
    if 'position' not in r.state_fields:
        raise ConfigError(f'system.state_fields must include position, got {list(r.state_fields)}')
    stray = sorted(set(r.angle_joints) - set(r.joints))
    if stray:
        raise ConfigError(f'system.angle_joints {stray} are not in system.joints {list(r.joints)}')
    if not r.action_low or len(r.action_low) != len(r.action_high):
        raise ConfigError(
            'system robot needs system.action_low and system.action_high, one number per actuator'
            f' and as many of each (got {len(r.action_low)} and {len(r.action_high)})'
        )
    bad = [i for i, (lo, hi) in enumerate(zip(r.action_low, r.action_high)) if not lo < hi]
    if bad:
        raise ConfigError(
            f'system.action_low must be below system.action_high for every actuator; not for {bad}'
        )
    ds, da = _dims(r)
    for key, size in (
        ('state_low', ds),
        ('state_high', ds),
        ('reward_target', ds),
        ('reward_state_weights', ds),
        ('reward_action_weights', da),
    ):
        n = len(getattr(r, key))
        if n not in (0, size):
            raise ConfigError(f'system.{key} needs {size} numbers (or none), got {n}')
    if len(r.state_low) != len(r.state_high):
        raise ConfigError('system.state_low and system.state_high need the same length')
    if s.topics.joints and tuple(s.topics.joints) != tuple(r.joints):
        raise ConfigError(
            'system robot takes its joints from system.joints; leave topics.joints empty'
        )


def _check_sizes(s: Setup) -> None:
    """
    Return the keys whose sizes follow the state and action dimensions.

    A MuJoCo model's are checked when it loads.
    """
    if s.system.name == 'mujoco':
        return
    ds, da = _dims(s.system)
    if s.system.name == 'lqr':
        for key, size in (('A', ds * ds), ('B', ds * da), ('Q', ds * ds), ('R', da * da)):
            if len(getattr(s.system, key)) != size:
                raise ConfigError(
                    f'system.{key} needs {size} numbers (row-major), got'
                    f' {len(getattr(s.system, key))}'
                )
    init = s.initial_state
    if init.kind == 'fixed' and len(init.value) % ds:
        raise ConfigError(
            f'initial_state.value needs a multiple of {ds} numbers, got {len(init.value)} (or '
            'initial_state.kind data: the episode starts of the logged data)'
        )
    if init.kind == 'uniform' and (len(init.low) != ds or len(init.high) != ds):
        raise ConfigError(f'initial_state.low and .high need {ds} numbers each')
    if s.behavior.kind == 'noisy-linear' and len(s.behavior.gain) != ds * da:
        raise ConfigError(
            f'behavior.gain needs {ds * da} numbers (action_dim x state_dim), got'
            f' {len(s.behavior.gain)}'
        )


def _check(s: Setup) -> None:
    """Cross-key checks that no single field's type or range can make."""
    if s.system.name == 'robot':
        _check_robot(s)
    _check_sizes(s)
    if not s.mixture.components:
        raise ConfigError('mixture.components must be a positive integer or a list of them')
    steps, per_epoch = s.baselines.steps, s.baselines.steps_per_epoch
    if steps > per_epoch and steps % per_epoch:
        raise ConfigError(
            f'baselines.steps ({steps}) must be a multiple of baselines.steps_per_epoch'
            f' ({per_epoch})'
        )
    if len(s.data.grid) != 3:
        raise ConfigError(
            f'data.grid needs three sizes (angles, velocities, actions), got {list(s.data.grid)}'
        )
    if s.sim.pace_by and s.sim.max_unrecorded >= s.recorder.queue_depth:
        raise ConfigError(
            f'sim.max_unrecorded ({s.sim.max_unrecorded}) must be below recorder.queue_depth '
            f"({s.recorder.queue_depth}): a paced sim must never overrun the recorder's queue"
        )
    if len(s.gradcheck.gain_std) != len(s.gradcheck.gain_mean):
        raise ConfigError('gradcheck.gain_mean and gradcheck.gain_std need the same length')


def flatten(tree: dict[str, Any], prefix: str = '') -> dict[str, Any]:
    """
    Nested dict to dotted keys, as ROS parameters name them.

    A key given both dotted and nested (``optimizer.lr`` beside ``optimizer: {lr: ...}``) is a
    ConfigError: one of the two would be silently lost.
    """
    out: dict[str, Any] = {}
    for key, value in tree.items():
        name = f'{prefix}{key}'
        inner = flatten(value, name + '.') if isinstance(value, dict) else {name: value}
        twice = sorted(inner.keys() & out.keys())
        if twice:
            raise ConfigError(f"config key '{twice[0]}' is given twice (dotted and nested)")
        out.update(inner)
    return out


def unflatten(flat: dict[str, Any]) -> dict[str, Any]:
    """
    Dotted keys back to a nested dict.

    A key that is both a value and a section (``optimizer: 5`` beside ``optimizer.lr: 0.1``) is
    a ConfigError.
    """
    tree: dict[str, Any] = {}
    for name, value in flat.items():
        node = tree
        *parents, leaf = str(name).split('.')
        for i, p in enumerate(parents):
            node = node.setdefault(p, {})
            if not isinstance(node, dict):
                raise ConfigError(
                    f"config key '{'.'.join(parents[:i + 1])}' is given both as a value and as"
                    f" the section of '{name}'"
                )
        if leaf in node and (isinstance(node[leaf], dict) or isinstance(value, dict)):
            raise ConfigError(
                f"config key '{name}' is given both as a value and as a section"
            )
        node[leaf] = value
    return tree


def dump_config(setup: Setup) -> str:
    """
    Return the resolved setup as a parameter file.

    :func:`load_setup` reads it back identically.
    """
    return yaml.safe_dump({'/**': {'ros__parameters': setup.to_tree()}}, sort_keys=False)


def dump_parameters(setup: Setup) -> str:
    """
    Return the setup as a ROS parameter file (``--params-file``).

    :func:`dump_config` without empty lists, which ROS cannot type; each dropped key must hold its
    default, so nothing changes.
    """
    flat, defaults = flatten(setup.to_tree()), flatten(Setup().to_tree())
    empty = [k for k, v in flat.items() if isinstance(v, list) and not v]
    changed = [k for k in empty if defaults.get(k) != []]
    if changed:
        raise ConfigError(
            f'config key(s) {", ".join(changed)} are empty lists: ROS parameters cannot hold '
            'an empty list, so they cannot be passed to a node'
        )
    tree = unflatten({k: v for k, v in flat.items() if k not in empty})
    return yaml.safe_dump({'/**': {'ros__parameters': tree}}, sort_keys=False)


def _range_text(meta: typing.Mapping[str, Any]) -> str:
    """'choices a | b' or 'range ≥ 0, < 1' of a field, or ''."""
    parts = []
    if meta.get('choices'):
        parts.append(' | '.join(map(str, meta['choices'])))
    for bound, sign in (('minimum', '≥'), ('above', '>'), ('maximum', '≤'), ('below', '<')):
        if meta.get(bound) is not None:
            parts.append(f'{sign} {_bound_text(meta[bound])}')
    return ', '.join(parts)


def _leaves() -> list[tuple[str, Any, dataclasses.Field]]:
    """Every (dotted key, resolved type hint, field) of the settings, in section order."""
    out: list[tuple[str, Any, dataclasses.Field]] = []

    def walk(cls: type, prefix: str) -> None:
        for f in fields(cls):
            tp = _hints(cls)[f.name]
            if _is_section(tp):
                walk(tp, f'{prefix}{f.name}.')
            else:
                out.append((f'{prefix}{f.name}', tp, f))
    walk(Setup, '')
    return out


def key_descriptions() -> dict[str, tuple[str, str]]:
    """
    Every dotted key with its one-line description and its choices or range.

    For descriptors and help.
    """
    return {key: (f.metadata['help'], _range_text(f.metadata)) for key, _, f in _leaves()}


def key_bounds(key: str) -> dict[str, float]:
    """
    Return the bounds of a dotted numeric key: its minimum/above/maximum/below that are set.

    What :func:`out_of_range` checks a number against; the command line's options that set a key
    take the key's bounds from here.
    """
    for name, _, f in _leaves():
        if name == key:
            return {b: f.metadata[b] for b, _, _ in _BOUNDS if f.metadata.get(b) is not None}
    raise KeyError(key)


def key_types() -> dict[str, Any]:
    """
    Return every dotted key with its resolved type hint.

    ``bool``, ``int``, ``float``, ``str``, ``tuple[X, ...]`` or ``float | str``: what a node
    declares each parameter as.
    """
    return {key: tp for key, tp, _ in _leaves()}


def annotated_yaml(setup: Setup) -> str:
    """
    Return the resolved setup as a parameter file with descriptions.

    Every key's description and range as a comment.
    """
    docs = key_descriptions()
    lines = ['/**:', '  ros__parameters:']

    def walk(obj: Any, prefix: str, indent: int) -> None:
        pad = ' ' * indent
        for f in fields(obj):
            value = getattr(obj, f.name)
            if dataclasses.is_dataclass(value):
                summary = inspect.getdoc(type(value)).splitlines()[0]
                lines.append(f'{pad}{f.name}:  # {summary}')
                walk(value, f'{prefix}{f.name}.', indent + 2)
                continue
            text = (
                yaml.safe_dump(
                    list(value) if isinstance(value, tuple) else value,
                    default_flow_style=True,
                    width=10_000,
                )
                .strip()
                .removesuffix('...')
                .strip()
            )
            help_, rng = docs[f'{prefix}{f.name}']
            lines.append(f"{pad}{f.name}: {text}  # {help_}{f' [{rng}]' if rng else ''}")
    walk(setup, '', 4)
    return '\n'.join(lines) + '\n'


def packaged_config(name: str) -> Path:
    """
    Return a config file shipped with the package.

    share/poem_ros/config (colcon) or the source tree's.
    """
    try:
        from ament_index_python.packages import get_package_share_directory
        share = Path(get_package_share_directory('poem_ros')) / 'config' / name
        if share.is_file():
            return share
    except (ImportError, LookupError, ValueError, OSError):
        pass
    return Path(__file__).resolve().parents[1] / 'config' / name
