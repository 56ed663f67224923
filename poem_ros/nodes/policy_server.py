r"""
The `policy_server` node: a learned actor in closed loop, hot-swapped without a restart.

Answers every ``<ns>/joint_states`` message with one command on ``<ns>/effort_controller/commands``
computed by a run's actor on ``policy_server.backend`` (onnxruntime on the run's actor.onnx, or
torch on its weights: :mod:`poem_ros.served_actor`), clamped to the torque limits, never NaN
(a non-finite output becomes zero effort, with a warning), then held to the rate limit
(``policy_server.max_rate``) and the soft position limits (``system.position_low/high``, within
``policy_server.position_margin``: :mod:`poem_ros.learn.command_limits`), each cut counted on
/diagnostics. When more than ``policy_server.max_unsupported_share`` of the states of the last
``policy_server.max_unsupported_s`` seconds lie outside the data the run was fitted on
(:mod:`poem_ros.learn.support`), the server deactivates itself: the safe command once, a WARN.
A run is trusted as a whole or not at all (the ROS-free load gate,
:mod:`poem_ros.learn.actor_gate`, decides): every file its summary.json lists is read once
(symlinks followed, but never outside ``policy_server.actor_dir`` for an announced run; regular
files under a size cap), checked against its SHA-256 and, with
``policy_server.trusted_key``, against the learner's signature; the actor is rebuilt from those
same bytes of the weights-only ``actor.state.pt`` (nothing unpickled, ``actor.pt2`` hashed but
never loaded). It is served only once it answers finite actions within the limits on a grid over
the state box and on the logged states the run keeps (``gate_states.npz``), is at a limit on no
more than ``policy_server.max_saturated`` of its commands on either, and goes back and forth across
its action range on no more than ``policy_server.max_chatter`` of the short lines through the
logged states. A path announced on
``policy_server.policy_topic`` (the learner's ``~/policy``) is loaded and checked in a background
thread and swapped in between two states, so no step is dropped; a path outside
``policy_server.actor_dir`` (default ``learner.out_dir``), too long or holding a control character
is refused unopened, and a run that does not load or answers badly is refused and the old actor
stays, with the reason logged and a WARN on /diagnostics. When no usable state (finite, with the
configured joints) has arrived for
``policy_server.stale_after`` seconds it publishes zero effort once and warns. The command
publisher exists only once an actor is loaded, so a lock-step sim waits for it. Latency is
published as p50/p99/max on ``~/latency``: the callback's own (state in to command out) and from
the state's publication to the command (the DDS source timestamp: queueing included), with the
states the queue dropped (sequence gaps) and those skipped as older than ``policy_server.max_age``.

    policy_server --ros-args --params-file config/pendulum.yaml \
        -p policy_server.actor:=runs/r/actor.pt2
"""

from __future__ import annotations

from pathlib import Path
import threading
import time
from typing import Any

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
import numpy as np
from poem_ros.bags.layout import node_topics, OTHER_JOINTS, state_spec
from poem_ros.envs.systems import make_system
from poem_ros.errors import PoemError
from poem_ros.learn.actor_gate import probe_states, trusted_path
from poem_ros.learn.command_limits import limits_of, position_slice
from poem_ros.learn.signing import serving_key
from poem_ros.learn.stamps import StampWatch
from poem_ros.learn.support import SupportWatch
from poem_ros.nodes.runtime import (Commands, config_from_node, header_ns, joint_merger,
                                    latched, NODE_OPTIONS, reliable, run_node, state_of,
                                    state_qos, status_array)
from poem_ros.nodes.server_health import health, Latency
from poem_ros.served_actor import load_served_actor, ServedActor
from poem_ros.settings import Setup
from rclpy.lifecycle import Node as LifecycleNode
from rclpy.lifecycle import State, TransitionCallbackReturn
from sensor_msgs.msg import JointState
from std_msgs.msg import String
import torch

__all__ = [
    'LIVE',
    'PolicyServerNode',
    'main',
]


LIVE = frozenset({'policy_server.actor', 'policy_server.stale_after', 'policy_server.max_age',
                  'policy_server.max_saturated', 'policy_server.max_chatter',
                  'policy_server.explore_std'})
"""Keys a ``ros2 param set`` changes while the server runs (an actor must pass the load gate
first); every other key is read once at start (policy_server.actor_dir and trusted_key above all:
they are what announced runs are trusted by)."""

SECTIONS = ('system', 'data', 'topics', 'policy_server', 'learner.out_dir')
"""The config the policy server reads (data: an LQR's state box, which actors are checked on;
learner.out_dir: the default actor_dir): the ROS parameters it declares."""


class PolicyServerNode(LifecycleNode):
    """
    States in, actor commands out while active; actors swapped in when announced or set.

    A lifecycle node: configure loads and checks policy_server.actor, activate starts the commands,
    deactivate sends policy_server.safe_command once and then nothing, cleanup drops the actor.
    policy_server.autostart (default) runs configure and activate at start, so ``ros2 run`` needs
    no lifecycle manager.
    """

    def __init__(self, **kwargs: Any) -> None:
        """Read the config, subscribe, and (autostart) configure and activate."""
        super().__init__(kwargs.pop('node_name', 'policy_server'), **NODE_OPTIONS, **kwargs)
        try:
            self._build()
        except Exception:  # a bad config or key: leave no half-built node in the graph
            self.destroy_node()
            raise
        if self.opts.autostart and self.trigger_configure() == TransitionCallbackReturn.SUCCESS:
            self.trigger_activate()

    def _build(self) -> None:
        """Read the config and the key, make the publishers, subscriptions and timers."""
        self.active = False
        torch.set_num_threads(1)
        self.cfg = config_from_node(self, SECTIONS, LIVE, self._apply)
        self.opts = self.cfg.policy_server
        self.system = make_system(self.cfg)
        self.probes = probe_states(*self.system.state_box())
        self.actor_dir = Path(self.opts.actor_dir or self.cfg.learner.out_dir).expanduser()
        self.key = self._trusted_key()
        self.spec = state_spec(self.cfg)
        self.merger = joint_merger(self.cfg)
        self.topics = node_topics(self.cfg, self.resolve_topic_name)
        self.commands = Commands(self.cfg)
        self.limits = limits_of(self.cfg)
        self.watch = SupportWatch(self.opts.max_unsupported_s, self.opts.max_unsupported_share)
        self.unsupported_stops = 0
        self.positions = position_slice(self.spec.fields, len(self.spec.joints))
        self.actor: ServedActor | None = None
        self.actor_path: str = ''
        self.swaps = 0
        self.refused_actors = 0
        self.answered = 0
        self.ignored = 0
        self.other_joints = 0
        self.clamped = 0
        self.nonfinite = 0
        self.failed = 0
        self.late = 0
        self.stamps = StampWatch()
        self._stamped: bool | None = None
        self.period = 1.0 / self.opts.rate_hz if self.opts.rate_hz > 0 else float(
            self.cfg.system.dt)
        self.deadline = (self.opts.deadline_ms / 1e3 if self.opts.deadline_ms > 0
                         else self.period)
        self.noise = np.random.default_rng(self.opts.seed)
        self.latency = Latency()
        self.too_old = 0
        self.pub_cmd = None
        self._last_state = time.monotonic()
        self._stale_reported = True
        self._loading = threading.Lock()
        self._pending: tuple[ServedActor, str] | None = None
        self.pub_latency = self.create_publisher(DiagnosticArray, '~/latency', reliable())
        self.pub_active = self.create_publisher(String, '~/active', latched())
        self.pub_status = self.create_publisher(DiagnosticArray, '~/status', latched())
        self.pub_diagnostics = self.create_publisher(DiagnosticArray, '/diagnostics', reliable())
        self._reported: dict[str, Any] = {}
        self._status_sent: dict[str, Any] | None = None
        self.create_subscription(
            JointState, self.topics.joint_states, self._on_state, state_qos(self.cfg)
        )
        self.policy_topic = self.resolve_topic_name(self.opts.policy_topic)
        self.create_subscription(String, self.policy_topic, self._on_policy, latched())
        self.create_timer(min(0.1, self.opts.stale_after / 2), self._check_stale)
        self.create_timer(max(0.1, float(self.opts.report_every_s)), self._report)
        self.create_timer(0.1, self._publish_status)
        self.latest: tuple[JointState, np.ndarray, int | None] | None = None
        if self.opts.rate_hz > 0:
            self.create_timer(1.0 / self.opts.rate_hz, self._on_tick)

    def _trusted_key(self) -> bytes | None:
        """Read policy_server.trusted_key (None: runs unsigned, said once)."""
        key, warnings = serving_key(self.opts.trusted_key, self.actor_dir)
        for line in warnings:
            self.get_logger().warning(line)
        if key is not None:
            self.get_logger().info(f'serving only runs signed by the key in'
                                   f' {self.opts.trusted_key}')
        return key

    def on_configure(self, state: State) -> TransitionCallbackReturn:
        """
        Load and check policy_server.actor.

        A failure fails the transition: nothing unchecked is ever served.
        """
        if not self.opts.actor:
            self.get_logger().info(
                f'no policy_server.actor given: waiting for one on {self.policy_topic}'
            )
            return TransitionCallbackReturn.SUCCESS
        if not self.load(self.opts.actor):
            return TransitionCallbackReturn.FAILURE
        self._install_pending()
        return TransitionCallbackReturn.SUCCESS

    def on_activate(self, state: State) -> TransitionCallbackReturn:
        """Start commanding (the rate limit and the support window start afresh)."""
        self.limits.reset()
        self.watch.reset()
        self.active = True
        self.get_logger().info(f'active: commanding on {self.topics.commands}')
        return super().on_activate(state)

    def on_deactivate(self, state: State) -> TransitionCallbackReturn:
        """policy_server.safe_command once, then no more commands."""
        self.active = False
        if self.pub_cmd is not None:
            self.pub_cmd.publish(self.commands.plain(self._safe_action()))
        self.get_logger().info(
            f'inactive: {self.opts.safe_command} command sent once, then silence'
        )
        return super().on_deactivate(state)

    def on_cleanup(self, state: State) -> TransitionCallbackReturn:
        """Drop the actor (configure loads it again)."""
        self.actor, self.actor_path, self._pending = None, '', None
        return TransitionCallbackReturn.SUCCESS

    def _safe_action(self) -> np.ndarray:
        """Zero, or the latest measured positions where asked (and each joint has one action)."""
        n = len(self.spec.joints)
        if (
            self.opts.safe_command == 'hold'
            and self.latest is not None
            and self.spec.action_dim == n
        ):
            return self.system.clip_actions(self.latest[1][:n])[0]
        return np.zeros(self.spec.action_dim)

    def _apply(self, new: Setup) -> None:
        """
        Apply a live parameter change (``ros2 param set``).

        Timing and the saturation gate at once, a new actor only from inside
        policy_server.actor_dir and once it passed the load gate (else the change is refused with
        the reason and the current actor stays).
        """
        actor = new.policy_server.actor
        if (
            actor and actor != self.opts.actor
        ):  # the graph reaches a parameter as it reaches a topic: trusted dir only
            self._queue(actor, True, new.policy_server.max_saturated,
                        new.policy_server.max_chatter)
        self.cfg, self.opts = new, new.policy_server
        self.get_logger().info(
            'live parameters applied: '
            + ', '.join(
                f'{k} {getattr(self.opts, k)}'
                for k in ('actor', 'stale_after', 'max_age', 'max_saturated', 'max_chatter',
                          'explore_std')
            )
        )

    def load(self, path: str, announced: bool = False) -> bool:
        """
        Load and check an actor and queue it for installation.

        On failure keep the current one and say why. An announced path must lie inside the trusted
        directory. Safe to call from any thread.
        """
        try:
            self._queue(path, announced, self.opts.max_saturated, self.opts.max_chatter)
        except Exception as exc:  # noqa: BLE001 - any failure to load is a refusal, never a crash
            self.refused_actors += 1
            keep = f'keeping {self.actor_path}' if self.actor is not None else 'still no actor'
            why = str(exc) if isinstance(exc, PoemError) else f'{type(exc).__name__}: {exc}'
            self.get_logger().error(f'{" ".join(why.split())[:400]}; {keep}')
            return False
        return True

    def _queue(self, path: str, trusted_only: bool, max_saturated: float,
               max_chatter: float) -> None:
        """
        Load and check an actor (from inside actor_dir only, where asked) and queue it.

        ActorError says why not.
        """
        with self._loading:
            root = None
            if trusted_only or self._inside_actor_dir(path):
                path, root = str(trusted_path(path, self.actor_dir)), self.actor_dir
            served = load_served_actor(path, self.system, self.probes, self.opts.backend,
                                       max_saturated, root, self.key, max_chatter, self.period)
            self._pending = (served, str(path))

    def _inside_actor_dir(self, path: str) -> bool:
        """Whether a configured path lies in actor_dir (its files are then held to it too)."""
        try:
            return Path(path).resolve().is_relative_to(self.actor_dir.resolve())
        except (OSError, ValueError):
            return False

    def _install_pending(self) -> None:
        """Swap in a loaded actor (executor thread, between two states)."""
        pending, self._pending = self._pending, None
        if pending is None:
            return
        self.actor, self.actor_path = pending
        sealed = self.actor.sealed
        self.limits.reset()
        self.watch.reset()
        self.swaps += 1
        if self.pub_cmd is None:
            self.pub_cmd = self.create_publisher(
                self.commands.msg_class, self.topics.commands, reliable()
            )
        self.pub_active.publish(String(data=self.actor_path))
        self.get_logger().info(
            f'serving run {sealed.run}: weights actor.state.pt sha256'
            f" {sealed.sha('actor.state.pt')[:16]}…, {len(sealed.data)} file(s) checked,"
            f" {'signature verified' if sealed.signed else 'unsigned'}, on"
            f' {self.actor.backend} (actor #{self.swaps})'
        )

    def _on_policy(self, msg: String) -> None:
        """Load an announced actor in the background; states keep being answered meanwhile."""
        if msg.data and msg.data != self.actor_path:
            threading.Thread(
                target=self.load, args=(msg.data, True), name='actor-load', daemon=True
            ).start()

    def _on_state(self, msg: JointState, info: dict[str, Any]) -> None:
        """
        One command per usable, recent state (or, at policy_server.rate_hz, on the latest one).

        Actor output, clamped, zero when non-finite. Only a usable state counts as fresh, so a
        stream of NaN or unknown-joint states ends in the stale zero command like silence does; a
        state sent more than ``max_age`` ago (a backlog) is skipped, not answered late.
        """
        t0 = time.perf_counter()
        self._install_pending()
        self.latency.count_drops(info)
        sent = info.get('source_timestamp')
        age = (time.time_ns() - sent) / 1e9 if sent else 0.0
        if self.opts.max_age > 0 and age > self.opts.max_age:
            self.too_old += 1
            self.get_logger().warning(
                f'state sent {age:.2f} s ago (more than policy_server.max_age): not answered '
                f'({self.too_old} so far)',
                throttle_duration_sec=2.0,
            )
            return
        state, why = state_of(msg, self.merger)
        if state is None and why == OTHER_JOINTS:
            self.other_joints += (
                1  # another driver's message (a gripper): not a state, not a fault
            )
            return
        if state is None:
            self.ignored += 1
            self.get_logger().warning(
                f'{why} (state ignored; {self.ignored} so far)', throttle_duration_sec=2.0
            )
            return
        self._last_state = time.monotonic()
        self._stale_reported = False
        self.latest = (msg, state, sent)  # the rate timer answers it, a safe 'hold' holds it
        if self.opts.rate_hz <= 0:
            self._command(msg, state, sent, t0)

    def _on_tick(self) -> None:
        """policy_server.rate_hz: one command on the latest state, while states are fresh."""
        self._install_pending()
        if self.latest is None or time.monotonic() - self._last_state >= self.opts.stale_after:
            return
        self._command(*self.latest, time.perf_counter())

    def _command(self, msg: JointState, state: np.ndarray, sent: int | None, t0: float) -> None:
        """
        Answer one state with the actor's command.

        Clamped, zero when non-finite, exploration noise where asked, then the rate and soft
        position limits; nothing while inactive. A policy off the run's data support for too long
        is deactivated instead.
        """
        actor = self.actor
        if actor is None or self.pub_cmd is None or not self.active:
            return
        stamp_ns = header_ns(msg)
        t = stamp_ns / 1e9 if stamp_ns else time.monotonic()
        if self._stamped is not None and self._stamped != bool(stamp_ns):
            self.limits.restart_clock()  # stamps and this host's clock are not one time line
        self._stamped = bool(stamp_ns)
        self._check_stamp(stamp_ns)
        if self._left_support(actor, state, t):
            return
        action = self._infer(actor, state)
        if action is None:
            action = self._safe_action()
        elif not np.all(np.isfinite(action)):
            self.nonfinite += 1
            self.get_logger().warning(
                f'actor output {action.tolist()} is not finite: zero effort sent '
                f'({self.nonfinite} so far)',
                throttle_duration_sec=2.0,
            )
            action = np.zeros(self.spec.action_dim)
        elif self.opts.explore_std > 0:
            action = action + self.noise.normal(0.0, self.opts.explore_std, size=action.shape)
        clipped = self.system.clip_actions(action)[0]
        self.clamped += bool(np.any(np.abs(clipped - action) > 1e-9))
        positions = state[self.positions] if self.positions is not None else None
        action = self.limits.apply(clipped, positions, t)
        self.pub_cmd.publish(self.commands.answer(msg, action))
        self.answered += 1
        self.latency.answered(t0, sent)

    def _infer(self, actor: ServedActor, state: np.ndarray) -> np.ndarray | None:
        """
        Return the actor's action on one state, or None where the safe command must go instead.

        None when the backend raises or answers the wrong size (one line, counted ``failed``) or
        answers after policy_server.deadline_ms (else the control period, 1/rate_hz or
        system.dt: counted ``late``, a WARN): a late command acts on a state that is gone. The
        graph's structure bounds its work (onnx_graph), so a call ends; this is the deadline on
        what it answers.
        """
        t0 = time.perf_counter()
        try:
            action = np.asarray(actor.answer(state.reshape(1, -1)), dtype=np.float64).reshape(-1)
        except Exception as exc:  # noqa: BLE001 - a failing backend: the safe command, node up
            return self._instead('failed', f'the actor failed on a state ({type(exc).__name__}:'
                                           f' {" ".join(str(exc).split())[:200]})')
        took = time.perf_counter() - t0
        if took > self.deadline:
            return self._instead('late', f'the actor answered after {took * 1e3:.1f} ms, more'
                                         f' than its deadline {self.deadline * 1e3:.1f} ms')
        if action.shape != (self.spec.action_dim,):
            return self._instead('failed', f'the actor answered {action.size} numbers for'
                                           f' {self.spec.action_dim} actions')
        return action

    def _instead(self, counter: str, why: str) -> None:
        """Count ``counter`` (failed or late) and say, throttled, that the safe command went."""
        setattr(self, counter, getattr(self, counter) + 1)
        self.get_logger().warning(
            f'{why}: {self.opts.safe_command} command sent ({getattr(self, counter)} {counter} so'
            ' far)', throttle_duration_sec=2.0)

    def _check_stamp(self, stamp_ns: int) -> None:
        """Count a stamp that repeats or goes back (the rate limit and support use valid gaps)."""
        fault = self.stamps.update(stamp_ns)
        if fault is not None:
            self.get_logger().warning(
                f'state stamp {fault} ({self.stamps.faults} such stamp(s) so far): its time is'
                ' not evidence, the rate limit and the support window take no time from it',
                throttle_duration_sec=2.0)

    def _left_support(self, actor: ServedActor, state: np.ndarray, t: float) -> bool:
        """
        Deactivate (safe command, WARN) once the recent states lie off the data too often.

        policy_server.max_unsupported_s and max_unsupported_share; True when it did.
        """
        if actor.support is None or self.opts.max_unsupported_s <= 0:
            return False
        outside = bool(actor.support.outside(state.reshape(1, -1))[0])
        if not self.watch.update(t, outside):
            return False
        self.unsupported_stops += 1
        self.get_logger().warning(
            f'{self.watch.share:.0%} of the states of the last {self.opts.max_unsupported_s:g} s'
            ' lie outside the data the run was fitted on (more than'
            f' policy_server.max_unsupported_share {self.opts.max_unsupported_share:g}):'
            f' deactivating, {self.opts.safe_command} command sent'
        )
        self.trigger_deactivate()
        return True

    def _check_stale(self) -> None:
        """Zero effort, once, when the state stream stops; install a newly loaded actor."""
        self._install_pending()
        idle = time.monotonic() - self._last_state
        if self._stale_reported or idle < self.opts.stale_after:
            return
        self._stale_reported = True
        if self.pub_cmd is None or not self.active:
            return
        self.pub_cmd.publish(self.commands.plain(np.zeros(self.spec.action_dim)))
        self.get_logger().warning(
            f'no state on {self.topics.joint_states} for {idle:.2f} s: zero effort sent'
        )

    def _publish_status(self) -> None:
        """
        ``~/status`` (latched) when it changes.

        The actor served and how many subscribers its command publisher has matched (``listeners``:
        from the writer's side, so a recorder counted there receives the first command — what
        ``poem demo`` waits for before it starts the sim).
        """
        values = {
            'actor': self.actor_path,
            'answered': self.answered,
            'listeners': self.pub_cmd.get_subscription_count() if self.pub_cmd is not None else 0,
        }
        if values == self._status_sent:
            return
        self._status_sent = values
        self.pub_status.publish(
            status_array(self, 'serving' if self.actor is not None else 'waiting', values)
        )

    def _report(self) -> None:
        """
        Latency and counts on ~/latency.

        The same with a level that means something on /diagnostics.
        """
        values = {
            **self.latency.summary(),
            'answered': self.answered,
            'ignored': self.ignored,
            'dropped': self.latency.dropped,
            'too_old': self.too_old,
            'nonfinite': self.nonfinite,
            'failed': self.failed,
            'late': self.late,
            'bad_stamps': self.stamps.faults,
            'swaps': self.swaps,
            'refused_actors': self.refused_actors,
            'actor': self.actor_path,
            'backend': self.actor.backend if self.actor is not None else '',
        }
        status = DiagnosticStatus(
            level=DiagnosticStatus.OK,
            name=f'{self.get_name()}: latency',
            message=f"{values['answered']} command(s)",
            hardware_id=self.get_fully_qualified_name(),
            values=[KeyValue(key=k, value=str(v)) for k, v in values.items()],
        )
        msg = DiagnosticArray(status=[status])
        msg.header.stamp = self.get_clock().now().to_msg()
        self.pub_latency.publish(msg)
        values.update(clamped=self.clamped, rate_limited=self.limits.rate_limited,
                      soft_limited=self.limits.soft_limited,
                      unsupported_stops=self.unsupported_stops)
        stale = time.monotonic() - self._last_state >= self.opts.stale_after
        level, message = health(values, self._reported, self.active, stale, self.opts.slow_ms)
        self._reported = values
        me = self.get_fully_qualified_name()
        health_msg = DiagnosticArray(status=[DiagnosticStatus(
            level=level, name=f'{me}: policy', message=message, hardware_id=me,
            values=[KeyValue(key=k, value=str(v)) for k, v in values.items()])])
        health_msg.header.stamp = msg.header.stamp
        self.pub_diagnostics.publish(health_msg)

    def close(self) -> None:
        """Log the final counts and latency."""
        s = self.latency.summary()
        lat = f", latency p50 {s['p50_us']:.0f} µs, p99 {s['p99_us']:.0f} µs" if s['count'] else ''
        sent = (
            f", sent to command p99 {s['sent_to_command_p99_us']:.0f} µs"
            if 'sent_to_command_p99_us' in s
            else ''
        )
        self.get_logger().info(
            f'answered {self.answered} state(s), ignored {self.ignored}, dropped by the queue '
            f'{self.latency.dropped}, too old {self.too_old}{lat}{sent}'
        )

    def destroy_node(self) -> None:
        """
        Destroy the node and its lifecycle state machine.

        rclpy's LifecycleNode leaves the machine's services (and with them the node and its DDS
        participant) alive, so a destroyed server would still answer discovery.
        """
        super().destroy_node()
        self._state_machine.destroy_when_not_in_use()


def main(args: list[str] | None = None) -> int:
    """Console script ``policy_server``."""
    return run_node(PolicyServerNode, args, __doc__)


if __name__ == '__main__':
    raise SystemExit(main())
