"""
The sections the ROS nodes read: the topic names and each node's own keys.

:class:`~poem_ros.settings.Setup` holds them under ``topics``, ``sim``, ``recorder``, ``learner``,
``policy_server``, ``teleop`` and ``shadow_check``. Free of ROS, so the aggregate imports it
without rclpy; beside nodes/ rather than in it, since every node imports the aggregate (a
sub-package circle otherwise).
"""

from __future__ import annotations

from dataclasses import dataclass

from poem_ros.envs.settings import SystemSettings
from poem_ros.errors import ConfigError
from poem_ros.schema import BIG, SEED_MAX, setting

__all__ = [
    'TopicSettings',
    'SimSettings',
    'RecorderSettings',
    'LearnerSettings',
    'PolicyServerSettings',
    'TeleopSettings',
    'ShadowCheckSettings',
    'check_command_limits',
]


@dataclass(frozen=True)
class TopicSettings:
    """
    Topic names (relative to the namespace unless absolute), joint mapping.

    Also how a bag without a reward topic is rewarded, where its actions come from, and the QoS
    of joint_states.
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
        1.0, 'lockstep (and realtime with wait_for_commander, for the first state): seconds to'
        ' wait for a command before stepping with the last one (zero at first)', above=0.0,
        maximum=3600.0
    )
    min_subscribers: int = setting(
        1, 'subscribers of joint_states awaited before the first episode', minimum=0, maximum=1000
    )
    wait_for_commander: bool = setting(
        False,
        'realtime: await a publisher on the commands topic before the first episode and hold'
        ' the first state until its answer, so a controller that starts late (a policy server'
        ' still checking its actor) misses none of the first steps (lockstep always awaits one)',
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
    cache: str = setting(
        '',
        "folder where each bag's transitions are kept once read and taken from while the bag's"
        ' files and the reading settings are unchanged (empty: learner.out_dir/bag-cache; none:'
        ' every fit reads every bag)',
    )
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
    deadline_ms: float = setting(
        0.0,
        'longest the actor may take on one state before the safe command goes instead (ms; '
        'counted late): a late command acts on a state that is gone; 0: the control period '
        '(1/rate_hz, else system.dt)',
        minimum=0.0,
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
    backend: str = setting(
        'onnxruntime',
        "what runs the actor: torch (rebuilt from the run's weights-only actor.state.pt) or "
        "onnxruntime (the run's actor.onnx, served once its contract names the run's weights "
        'and it answers as they do on the gate states; the default: measured faster, p50 and p99, '
        'by poem bench ros); both pass the same load gate; a run without actor.onnx needs torch',
        choices=('torch', 'onnxruntime'),
    )
    max_rate: tuple[float, ...] = setting(
        [],
        "largest change of each actuator's command per second (N·m/s for efforts, rad/s or m/s "
        'for position targets), between the command sent last and the next, timed by the '
        "states' stamps; one per actuator, or one for all; empty or 0: no rate limit",
        minimum=0.0,
        maximum=BIG,
    )
    position_margin: float = setting(
        0.05,
        "distance (rad or m) to a joint's soft position limit (system.position_low/high) within "
        'which a command that pushes the joint further is cut',
        minimum=0.0,
        maximum=1000.0,
    )
    command_kind: str = setting(
        'effort',
        'what each command sets, one actuator per joint where soft position limits are set: '
        'effort (a torque or force: near a limit, one pushing further is cut to 0) or position '
        '(a target: clamped into [low + position_margin, high - position_margin])',
        choices=('effort', 'position'),
    )
    max_unsupported_s: float = setting(
        1.0,
        'deactivate (safe_command, a WARN) when, over the last this many seconds, more than '
        'max_unsupported_share of the states lay outside the data the run was fitted on (where '
        'its model knows nothing); 0: never',
        minimum=0.0,
        maximum=3600.0,
    )
    max_unsupported_share: float = setting(
        0.5,
        'the share of states outside the fitted data, over max_unsupported_s, beyond which the '
        'server deactivates',
        minimum=0.0,
        maximum=1.0,
    )


@dataclass(frozen=True)
class ShadowCheckSettings:
    """
    The shadow_check node: the deploy check on the robot's live states.

    Beside a policy server whose topics.commands point where no controller listens.
    """

    run: str = setting('', 'the run the shadow policy server serves (empty: policy_server.actor)')
    states: int = setting(
        500, 'answered states compared before the report (then the node ends)', minimum=2,
        maximum=10**6
    )
    tolerance: float = setting(
        1e-6, 'largest difference between a command the server sent and the offline one',
        minimum=0.0, maximum=1.0
    )
    max_outside: float = setting(
        0.05, "largest share of the live states outside the run's data that passes",
        minimum=0.0, maximum=1.0
    )
    timeout_s: float = setting(
        300.0, 'seconds to wait for the states before reporting on what came', above=0.0,
        maximum=86400.0
    )


@dataclass(frozen=True)
class TeleopSettings:
    """
    The teleop node: a person's gamepad (sensor_msgs/Joy) as commands.

    The demonstrations a recorder logs.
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


def check_command_limits(system: SystemSettings, ps: PolicyServerSettings, joints: int,
                         action_dim: int) -> None:
    """
    Check the policy server's command limits against the state's joints and the actuators.

    Soft position limits: none or one per joint, low below high with room for the margin on both
    sides, one actuator per joint (actuator i moves joint i); ``policy_server.max_rate``: none,
    one for all or one per actuator. The config's checks run it where the config alone gives the
    dimensions, :func:`poem_ros.learn.command_limits.limits_of` on the built system.
    """
    low, high = system.position_low, system.position_high
    if len(ps.max_rate) not in (0, 1, action_dim):
        raise ConfigError(
            f'policy_server.max_rate needs one number per actuator ({action_dim}), one for all or'
            f' none, got {len(ps.max_rate)}'
        )
    if not low and not high:
        return
    if len(low) != joints or len(high) != joints:
        raise ConfigError(
            f'system.position_low and system.position_high need one number per joint of the state'
            f' ({joints}) or none, got {len(low)} and {len(high)}'
        )
    room = 2 * ps.position_margin
    narrow = [i for i, (lo, hi) in enumerate(zip(low, high)) if not hi - lo > room]
    if narrow:
        raise ConfigError(
            'system.position_low must be below system.position_high by more than twice'
            f' policy_server.position_margin ({ps.position_margin:g}) for every joint; not for'
            f' joint(s) {narrow}'
        )
    if action_dim != joints:
        raise ConfigError(
            f'system.position_low/high with policy_server.command_kind {ps.command_kind} need one'
            f' actuator per joint (actuator i moves joint i), but there are {action_dim}'
            f' actuator(s) for {joints} joint(s)'
        )
