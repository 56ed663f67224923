"""
Every setting of one task: the aggregate of the config sections, loaded and checked once.

A :class:`Setup` holds one frozen section per config section, each defined beside the code that
reads it (core/, envs/, learn/, baselines/ and node_settings.py; the engine that types, ranges and
describes their keys is :mod:`poem_ros.schema`). :func:`load_setup` merges a file's
``/**: ros__parameters:`` section (and, for a node, its own section) over the defaults into one
Setup; an unknown key, a wrong type, a value out of its range and a duplicate key are
:class:`~poem_ros.errors.ConfigError` s of one line naming the key, and the checks across sections
(sizes that follow the system's dimensions, a robot's joints and limits) run once on the whole.
Everything else reads attributes of a Setup.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from poem_ros.baselines.settings import BaselineSettings, OFFLINE_RL
from poem_ros.bounded_yaml import load_yaml
from poem_ros.core.settings import (MixtureSettings, NopgSettings, QValueSettings,
                                    TransitionSettings)
from poem_ros.envs.base import checked_joints
from poem_ros.envs.settings import (BehaviorSettings, DataSettings, EvaluateSettings, GAMMA,
                                    GradcheckSettings, InitialStateSettings, SystemSettings)
from poem_ros.errors import ConfigError
from poem_ros.learn.settings import (AveragerSettings, GuardSettings, METHODS, OptimizerSettings,
                                     PolicySettings, RolloutSettings)
from poem_ros.node_settings import (check_command_limits, LearnerSettings, PolicyServerSettings,
                                    RecorderSettings, ShadowCheckSettings, SimSettings,
                                    TeleopSettings, TopicSettings)
from poem_ros.schema import build, flatten, merge_trees, setting, tree_of, unflatten

__all__ = [
    'Setup',
    'load_setup',
    'setup_from_tree',
    'setup_from_text',
    'packaged_config',
]


@dataclass(frozen=True)
class Setup:
    """
    Every setting of one task, resolved and checked once.

    What `poem`, a fit, the reports and the nodes read.
    """

    system: SystemSettings = field(default_factory=SystemSettings)
    gamma: float = setting(GAMMA, 'discount factor', minimum=0.0, below=1.0)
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
    shadow_check: ShadowCheckSettings = field(default_factory=ShadowCheckSettings)

    def to_tree(self) -> dict[str, Any]:
        """
        Return the nested dict of every key (lists as lists), in section order.

        What config.yaml holds.
        """
        return tree_of(self)

    def override(self, tree: dict[str, Any]) -> Setup:
        """
        Return a new Setup with a (partial) nested tree of keys merged over this one.

        Checked as a file is.
        """
        return setup_from_tree(merge_trees(self.to_tree(), tree))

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


def setup_from_tree(tree: dict[str, Any] | None) -> Setup:
    """Return a full, checked Setup from a (partial) nested tree, e.g. a node's ROS parameters."""
    setup = build(Setup, tree or {})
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
        tree = merge_trees(tree, overrides)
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
    Check the keys whose sizes follow the state and action dimensions.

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


def _check_limits(s: Setup) -> None:
    """
    Check the command limits where the config alone gives the dimensions.

    A MuJoCo model's joints are known when it loads
    (:func:`~poem_ros.node_settings.check_command_limits` then).
    """
    if s.system.name == 'mujoco':
        return
    joints = 0
    if s.system.position_low or s.system.position_high:
        from poem_ros.envs.systems import make_system  # builds the system: only with soft limits
        joints = len(checked_joints(make_system(s), s.topics.joints))
    check_command_limits(s.system, s.policy_server, joints, _dims(s.system)[1])


def _check(s: Setup) -> None:
    """Cross-key checks that no single field's type or range can make."""
    if s.system.name == 'robot':
        _check_robot(s)
    _check_sizes(s)
    _check_limits(s)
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


def packaged_config(name: str) -> Path:
    """
    Return a config file shipped with the package.

    share/poem_ros/config (colcon) or the source tree's.
    """
    try:
        # ament_index: there only on a colcon install, so a source tree works without it
        from ament_index_python.packages import get_package_share_directory
        share = Path(get_package_share_directory('poem_ros')) / 'config' / name
        if share.is_file():
            return share
    except (ImportError, LookupError, ValueError, OSError):
        pass
    return Path(__file__).resolve().parents[1] / 'config' / name
