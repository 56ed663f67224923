"""
The sections a fit reads beyond the core, and the methods a fit can run.

:class:`~poem_ros.settings.Setup` holds them under ``averager``, ``rollout``, ``guard``, ``policy``
and ``optimizer``; learn/averager.py, learn/rollout.py and learn/objective.py read them.
"""

from __future__ import annotations

from dataclasses import dataclass

from poem_ros.baselines.settings import OFFLINE_RL
from poem_ros.schema import BIG, setting

__all__ = [
    'ESTIMATORS',
    'METHODS',
    'AveragerSettings',
    'RolloutSettings',
    'GuardSettings',
    'PolicySettings',
    'OptimizerSettings',
]

ESTIMATORS = ('poem', 'nopg', 'semi', 'averager', 'rollout')
"""Estimators behind the one optimiser: POEM's mixture, NOPG's kernels, the mixture with a
semi-gradient, averager POEM (a state-centre value basis over the mixture's local linear
dynamics) and rollout (policy search through rollouts of those dynamics, held to the data's
support: robots with many joints)."""


METHODS = ESTIMATORS + OFFLINE_RL
"""Every value of the config's ``method`` (and of ``poem fit --method`` / ``poem compare
--methods``)."""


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
    max_transitions: int = setting(
        200_000,
        'the model is fitted to at most this many logged transitions: whole episodes drawn'
        ' (seeded) until the next would pass it; 0: every one',
        minimum=0,
        maximum=10**9,
    )
    starts: int = setting(
        64, 'µ0 states a rollout starts from (a seeded subset)', minimum=1, maximum=10**5
    )
    start_states: str = setting(
        'episodes',
        'where the rollouts start: episodes (initial_state, e.g. the logged episode starts) or'
        ' logged (a seeded sample of every logged state: short rollouts branched from the whole'
        ' log, as MOPO does)',
        choices=('episodes', 'logged'),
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
    ensemble: int = setting(
        1,
        'B dynamics models, each fitted on a bootstrap of the logged episodes: the rollouts'
        ' follow their mean and pay for their disagreement (1: one model, no ensemble penalty)',
        minimum=1,
        maximum=100,
    )
    ensemble_model: str = setting(
        'mixture',
        "what each of the ensemble's members is: mixture (local linear experts at k_g, as the"
        ' single model), mlp (a probabilistic MLP, Gaussian outputs, as MBPO and MOPO use) or'
        ' auto (both fitted on the training episodes, the lower held-out H-step error kept)',
        choices=('mixture', 'mlp', 'auto'),
    )
    mlp_hidden: tuple[int, ...] = setting(
        [200, 200, 200], 'rollout.ensemble_model mlp: hidden widths of each member',
        minimum=1, maximum=4096,
    )
    mlp_epochs: int = setting(
        200, 'rollout.ensemble_model mlp: most training epochs of a member (it stops 20 epochs'
        ' after its held-out error last improved)', minimum=1, maximum=100000,
    )
    uncertainty: float | str = setting(
        'auto',
        "λ of the ensemble penalty λ · u per model step, u the farthest member's distance from"
        ' the mean (standardised state units): auto (median H-step return error / median summed'
        ' u over held-out windows, 0 where the two are not positively rank-correlated) or a'
        ' number (0: none)',
        choices=('auto',),
        minimum=0.0,
        maximum=BIG,
    )
    critic: str = setting(
        'off',
        'a value beyond the horizon: td (Ĵ ends in γ^T V(s_T), V an MLP fitted by TD(λ) to the'
        " actor's model rollouts after each gradient step, the gradient through both) or off"
        ' (Ĵ stops at T)',
        choices=('off', 'td'),
    )
    critic_hidden: tuple[int, ...] = setting(
        [64, 64], 'rollout.critic td: hidden widths of V', minimum=1, maximum=4096,
    )
    critic_lambda: float = setting(
        0.95, 'rollout.critic td: λ of the TD(λ) targets (0 one-step, 1 the whole rollout)',
        minimum=0.0, maximum=1.0,
    )
    critic_steps: int = setting(
        5, "rollout.critic td: V's Adam steps after each of the actor's", minimum=1,
        maximum=10**4,
    )
    critic_warmup: int = setting(
        500, "rollout.critic td: V's Adam steps on the starting actor's rollouts before the"
        " actor's first", minimum=0, maximum=10**6,
    )
    critic_lr: float = setting(
        0.001, "rollout.critic td: V's Adam learning rate", above=0.0, maximum=10.0,
    )
    error_steps: int = setting(
        10,
        'H of the held-out H-step error (open loop under the logged actions) that is reported'
        ' for the models and calibrates the ensemble penalty',
        minimum=1,
        maximum=10**4,
    )


@dataclass(frozen=True)
class GuardSettings:
    """
    What keeps the optimiser from exploiting the model.

    Held-out selection of the iterate, an ensemble of mixtures and a penalty on unsupported
    actions.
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
