"""
The `sim` node: the pendulum or the LQR over topics, in real time or in lock step.

Publishes, per step and in this order, ``<ns>/reward`` (of the step), ``<ns>/joint_states``
(stamped with sim time, effort = the applied action, empty on an episode's first state) and, at
an episode's start or end, ``<ns>/episode`` ``[id, event]``. Subscribes
``<ns>/effort_controller/commands``: zero-order hold, clamped to the limits, a wrong length or a
NaN refused with a throttled warning. ``sim.mode: realtime`` steps on a timer at 1/dt (wall clock,
or the ROS clock with ``sim.clock: ros``); ``lockstep`` steps as soon as the command answering
the last state arrives (or after ``sim.lockstep_timeout``, holding the last command); with
``sim.wait_for_commander`` a realtime sim also waits for a commander and holds the first episode's
first state until its answer arrives (at most ``sim.lockstep_timeout``). A command
names the state it answers by its stamp (its layout's ``answers:SEC.NANOSEC`` label, which the
behaviour and the policy server set): late answers, second answers and, with several commanders,
untagged commands are counted and not applied. Stamps advance a nanosecond per episode, so an
episode's first state never shares the previous one's last stamp.

With ``sim.pace_by`` (a recorder's ``~/status``) a lock-step sim never runs more than
``sim.max_unrecorded`` messages ahead of what the recorder has written, and any sim finishes only
once the recorder holds every message it published (``sim.pace_timeout`` without progress stops it
with status 1). It publishes ``~/status`` (latched): the messages published per topic and the
commands heard, 'finished' at the end, which ``poem demo`` checks the bag against; with
``sim.status_subscribers`` the first episode waits until that many readers of it have matched, so
a short run cannot end before its final counts have a reader.

    sim --ros-args --params-file config/pendulum.yaml -p sim.mode:=lockstep
"""

from __future__ import annotations

import time
from typing import Any

from diagnostic_msgs.msg import DiagnosticArray
import numpy as np
from poem_ros.bags.layout import EpisodeEvent, joint_state_fields, node_topics, state_spec
from poem_ros.envs.simulator import check_command, EpisodeSim, Step
from poem_ros.envs.systems import make_system
from poem_ros.nodes.runtime import (Commands, config_from_node, latched, NODE_OPTIONS,
                                    PUBLISHER_DEPTH, reliable, run_node, stamp, status_array,
                                    status_values)
from rclpy.clock import Clock, ClockType
from rclpy.duration import Duration
from rclpy.node import Node
from rosgraph_msgs.msg import Clock as ClockMsg
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64, Int64MultiArray
from std_srvs.srv import Trigger

__all__ = ['SimNode', 'main']

SECTIONS = ('system', 'initial_state', 'data', 'topics', 'sim')
"""The config sections the sim reads (data: the start box of initial_state.kind data): the ROS
parameters it declares."""


class SimNode(Node):
    """Runs :class:`EpisodeSim` and moves its states, rewards and commands over topics."""

    def __init__(self, **kwargs: Any) -> None:
        """
        Read the config from parameters.

        publishers, the command subscription, the reset service.
        """
        super().__init__(kwargs.pop('node_name', 'sim'), **NODE_OPTIONS, **kwargs)
        self.cfg = config_from_node(self, SECTIONS)
        self.opts = self.cfg.sim
        self.sim = EpisodeSim(make_system(self.cfg), self.opts.seed, self.opts.terminate_above,
                              log=bool(self.opts.transition_log))
        self.spec = state_spec(self.cfg)
        self.topics = node_topics(self.cfg, self.resolve_topic_name)
        self.lockstep = self.opts.mode == 'lockstep'
        self.finished = self.failed = False
        self.rejected = 0
        self.timeouts = 0
        self.unpaired = 0
        self._last_stamp: int | None = None
        self._tagged = False
        self._command = np.zeros(self.sim.system.action_dim)
        self._answer: np.ndarray | None = None
        self._awaiting_since: float | None = None
        self._ending = False
        self._started = False
        self._first_since: float | None = None
        self._wait_since = time.monotonic()
        self.published = dict.fromkeys(
            (self.topics.joint_states, self.topics.reward, self.topics.episode), 0
        )
        self.heard = 0
        self.recorded: dict[str, int] | None = None
        self.matched: dict[str, int] = {}
        self._held = self._closing = False
        self._progress_at = time.monotonic()
        # A deep publisher history: a subscriber that lags (a recorder on a loaded machine, while
        # lock step runs
        # hundreds of steps a second) is still sent every step; a controller's own shallow queue
        # keeps only the newest.
        self.pub_state = self.create_publisher(
            JointState, self.topics.joint_states, reliable(PUBLISHER_DEPTH)
        )
        self.pub_reward = self.create_publisher(
            Float64, self.topics.reward, reliable(PUBLISHER_DEPTH)
        )
        self.pub_episode = self.create_publisher(
            Int64MultiArray, self.topics.episode, reliable(PUBLISHER_DEPTH)
        )
        self.pub_clock = (
            self.create_publisher(ClockMsg, '/clock', reliable())
            if self.opts.publish_clock
            else None
        )
        self.commands = Commands(self.cfg)
        self.create_subscription(
            self.commands.msg_class, self.topics.commands, self._on_command, reliable()
        )
        self.pub_status = self.create_publisher(DiagnosticArray, '~/status', latched())
        if self.opts.pace_by:
            self.create_subscription(
                DiagnosticArray, self.opts.pace_by, self._on_recorder, latched()
            )
        self.create_service(Trigger, '~/reset', self._on_reset)
        dt = float(self.cfg.system.dt)
        if self.lockstep:
            self.create_timer(min(0.05, self.opts.lockstep_timeout / 4), self._lockstep_tick,
                              clock=Clock(clock_type=ClockType.STEADY_TIME))
        else:
            clock = None if self.opts.clock == 'ros' else Clock(clock_type=ClockType.STEADY_TIME)
            self.create_timer(dt, self._realtime_tick, clock=clock)
        self.get_logger().info(
            f'{self.sim.system.name} on {self.topics.namespace}, {self.opts.mode}, dt {dt} s, '
            f'{self.sim.steps_per_episode} steps per episode, '
            f"{self.opts.episodes or 'unlimited'} episode(s), seed {self.opts.seed}")

    def _ready(self) -> bool:
        """Whether enough subscribers (and, in lock step, a commander) are matched to start."""
        if self._started:
            return True
        subs = self.count_subscribers(self.topics.joint_states)
        awaits = self.lockstep or self.opts.wait_for_commander
        commander = not awaits or self.count_publishers(self.topics.commands) > 0
        watchers = self.pub_status.get_subscription_count()
        if (
            subs >= self.opts.min_subscribers
            and commander
            and watchers >= self.opts.status_subscribers
            and self._recorder_matched()
        ):
            self._started = True
            return True
        waited = time.monotonic() - self._wait_since
        if self.opts.start_timeout > 0.0 and waited > self.opts.start_timeout:
            self.failed = True
            self._finish(f'failed: nothing to run with after {waited:.1f} s')
            self.get_logger().error(
                f'gave up after {waited:.1f} s waiting for {self.opts.min_subscribers} '
                f'subscriber(s) of {self.topics.joint_states} (have {subs}), a '
                f'commander on {self.topics.commands}'
                + (
                    f', {self.opts.status_subscribers} subscriber(s) of '
                    f'{self.pub_status.topic_name} (have {watchers})'
                    if self.opts.status_subscribers
                    else ''
                )
                + (
                    f' and the recorder on {self.opts.pace_by} matched to every publisher'
                    if self.opts.pace_by
                    else ''
                )
            )
        return False

    def _on_command(self, msg: Any) -> None:
        """
        Keep a valid command (zero-order hold).

        In lock step the first command tagged with the awaited state's stamp is applied; one tagged
        with another state's (late), a second answer, and an untagged command once tagged answers
        come or while more than one commander is matched, are not.
        """
        self.heard += 1
        action, why = check_command(self.commands.values(msg), self.sim.system)
        if action is None:
            self.rejected += 1
            self.get_logger().warning(
                f'{why} on {self.topics.commands} (refused; {self.rejected} so far)',
                throttle_duration_sec=2.0,
            )
            return
        if self.lockstep and not self._pairs(self.commands.answered(msg)):
            return
        self._command = action
        self._first_since = None
        if self.lockstep and self._awaiting_since is not None:
            self._awaiting_since = None
            self._advance_when_recorded()

    def _pairs(self, answers: int | None) -> bool:
        """Whether a lock-step command answers the state awaited; counts and says why when not."""
        if answers is None:
            if not self._tagged and self.count_publishers(self.topics.commands) <= 1:
                # one commander that does not tag (ros2 topic pub, a foreign controller):
                # zero-order hold
                return True
        else:
            self._tagged = True
            if answers == self._last_stamp and self._awaiting_since is not None:
                return True
        self.unpaired += 1
        what = (
            'an untagged command (another commander?) for'
            if answers is None
            else (
                'a second answer to'
                if answers == self._last_stamp
                else 'an answer to another state than'
            )
        )
        self.get_logger().warning(
            f'{what} the last state on {self.topics.commands}: not applied ({self.unpaired} '
            'so far; more than one commander?)',
            throttle_duration_sec=2.0,
        )
        return False

    def _on_recorder(self, msg: DiagnosticArray) -> None:
        """
        Take the recorder's written counts.

        Progress is noted; a held step or the finish is released once the recorder caught up.
        """
        _, values = status_values(msg)
        counts = {t: int(v) for t, v in values.items() if t.startswith('/') and v.isdigit()}
        self.matched = {t.removeprefix('matched:'): int(v) for t, v in values.items()
                        if t.startswith('matched:') and v.isdigit()}
        if counts != self.recorded:
            self._progress_at = time.monotonic()
        self.recorded = counts
        self._release()

    def _recorder_matched(self) -> bool:
        """
        Whether the recorder has matched every publisher of each topic it records.

        As many as this sim sees (the sim's own, the commander's), so that no first message is lost
        to it; always true when not paced.
        """
        if not self.opts.pace_by:
            return True
        if self.recorded is None:
            return False
        topics = (*self.published, self.topics.commands)
        return all(self.matched.get(t, 1 << 30) >= self.count_publishers(t) for t in topics)

    def unrecorded(self) -> int:
        """
        Return the most messages on one topic the paced recorder has not written.

        Published ones, or heard ones for commands; 0 when the sim is not paced.
        """
        if not self.opts.pace_by:
            return 0
        counts = {**self.published, self.topics.commands: self.heard}
        if (
            self.recorded is None
        ):  # no word from the recorder yet: more than allowed, so nothing runs ahead
            return self.opts.max_unrecorded + max(counts.values()) + 1
        return max(n - self.recorded.get(t, n) for t, n in counts.items())

    def _advance_when_recorded(self) -> None:
        """
        Step now, or hold the step until the recorder is within ``sim.max_unrecorded``.

        Lock step with pacing.
        """
        if self.unrecorded() > self.opts.max_unrecorded:
            if not self._held:
                self._held, self._progress_at = True, time.monotonic()
            return
        self._held = False
        self._advance()

    def _release(self) -> None:
        """
        Let a held step or a pending finish go ahead once the recorder allows it.

        A recorder that stopped writing for ``sim.pace_timeout`` stops the sim with status 1.
        """
        if self.finished:
            return
        if self._closing and self.unrecorded() <= 0:
            self._finish('finished')
        elif self._held:
            self._advance_when_recorded()
        if (
            self._held or self._closing
        ) and time.monotonic() - self._progress_at > self.opts.pace_timeout:
            have = ', '.join(
                f'{t} {self.recorded.get(t, 0) if self.recorded else 0} of {n}'
                for t, n in {**self.published, self.topics.commands: self.heard}.items()
            )
            self.get_logger().error(f'the recorder on {self.opts.pace_by} wrote nothing new for '
                                    f'{self.opts.pace_timeout:g} s ({have}); stopping')
            self.failed = True
            self._finish(f'failed: the recorder stopped writing ({have})')

    def _finish(self, state: str) -> None:
        """Publish the final counts on ``~/status`` and end the node."""
        self._closing = False
        self.pub_status.publish(status_array(self, state, self.counts(), error=self.failed))
        self.finished = True

    def counts(self) -> dict[str, int]:
        """Messages published per topic, commands heard, steps and episodes run."""
        return {
            **self.published,
            self.topics.commands: self.heard,
            'steps': self.sim.total_steps,
            'episodes': self.sim.episode + 1,
            'refused': self.rejected,
            'lockstep_timeouts': self.timeouts,
            'unpaired': self.unpaired,
        }

    def close(self) -> None:
        """
        Before the process exits.

        Give the last ``~/status`` (and the layout topics' history) up to a few seconds to reach
        their subscribers.
        """
        deadline = time.monotonic() + 5.0
        for pub in (self.pub_status, self.pub_state, self.pub_reward, self.pub_episode):
            pub.wait_for_all_acked(Duration(seconds=max(0.0, deadline - time.monotonic())))

    def _on_reset(self, request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        """End the current episode (marked truncated) and start the next."""
        ended = self.sim.episode
        if self.sim.running:
            self._publish_event(EpisodeEvent.TRUNCATED)
            self.sim.end()
        self._ending = False
        self._begin_episode()
        response.success = True
        response.message = f'episode {ended} ended, episode {self.sim.episode} started'
        return response

    def _publish_state(self, state: np.ndarray, effort: np.ndarray) -> None:
        """joint_states stamped with the sim time; /clock too when asked."""
        t = self.sim.time_ns()
        names, position, velocity = joint_state_fields(state, self.spec)
        msg = JointState(name=names, position=position.tolist(), velocity=velocity.tolist(),
                         effort=np.asarray(effort, np.float64).tolist())
        msg.header.stamp = stamp(t)
        self._last_stamp = t
        self.pub_state.publish(msg)
        self.published[self.topics.joint_states] += 1
        if self.pub_clock is not None:
            self.pub_clock.publish(ClockMsg(clock=stamp(t)))

    def _publish_event(self, event: EpisodeEvent) -> None:
        """``[episode id, event]`` on the episode topic."""
        self.pub_episode.publish(Int64MultiArray(data=[self.sim.episode, int(event)]))
        self.published[self.topics.episode] += 1

    def _begin_episode(self) -> None:
        """Start an episode, or finish when the configured number has run."""
        if self.opts.episodes and self.sim.episode + 1 >= self.opts.episodes:
            self.get_logger().info(
                f'{self.opts.episodes} episode(s) done ({self.sim.total_steps} steps, '
                f'{self.rejected} command(s) refused, {self.timeouts} lock-step timeout(s), '
                f'{self.unpaired} command(s) not answering the awaited state)'
                + (
                    f'; waiting for the recorder on {self.opts.pace_by}'
                    if self.opts.pace_by
                    else ''
                )
            )
            self._closing = True
            self._progress_at = time.monotonic()
            self._release()
            return
        state = self.sim.reset()
        self._command = np.zeros(self.sim.system.action_dim)
        self._publish_state(state, np.empty(0))
        self._publish_event(EpisodeEvent.START)
        self._await()

    def _publish_step(self, step: Step) -> None:
        """Reward, then the reached state, then the end event if the episode ended."""
        self.pub_reward.publish(Float64(data=step.reward))
        self.published[self.topics.reward] += 1
        self._publish_state(step.state, step.action)
        if step.done:
            self._publish_event(
                EpisodeEvent.TERMINATED if step.terminated else EpisodeEvent.TRUNCATED
            )
            if self.opts.transition_log:
                self.sim.save_log(self.opts.transition_log)

    def _await(self) -> None:
        """In lock step, wait for the command answering the state just published."""
        if self.lockstep:
            self._awaiting_since = time.monotonic()

    def _advance(self) -> None:
        """One step with the held command; after an episode's last state, the next episode."""
        if self._ending:
            self._ending = False
            self._begin_episode()
            return
        step = self.sim.step(self._command)
        self._publish_step(step)
        self._ending = step.done
        self._await()

    def _lockstep_tick(self) -> None:
        """Start when ready; step with the held command when the answer is late."""
        if self.finished or not self._ready():
            return
        if self._held or self._closing:
            self._release()
            return
        if not self.sim.running and not self._ending and self._awaiting_since is None:
            self._begin_episode()
            return
        if (
            self._awaiting_since is not None
            and time.monotonic() - self._awaiting_since > self.opts.lockstep_timeout
        ):
            self.timeouts += 1
            self.get_logger().warning(
                f'no command within {self.opts.lockstep_timeout} s on {self.topics.commands}; '
                f'stepping with the last one ({self.timeouts} timeout(s))',
                throttle_duration_sec=2.0,
            )
            self._awaiting_since = None
            self._advance_when_recorded()

    def _realtime_tick(self) -> None:
        """One step per period with the latest command; a new episode after one ends."""
        if self.finished or not self._ready():
            return
        if self._closing:
            self._release()
            return
        if not self.sim.running:
            self._ending = False
            self._begin_episode()
            if self.opts.wait_for_commander and self.sim.episode == 0 and not self.heard:
                self._first_since = time.monotonic()
            return
        if self._first_since is not None:
            if time.monotonic() - self._first_since <= self.opts.lockstep_timeout:
                return  # the first state waits for its answer: no uncommanded first steps
            self._first_since = None
            self.get_logger().warning(
                f'no command within {self.opts.lockstep_timeout} s of the first state on'
                f' {self.topics.commands}: stepping with zero effort')
        self._advance()


def main(args: list[str] | None = None) -> int:
    """Console script ``sim``."""
    return run_node(SimNode, args, __doc__)


if __name__ == '__main__':
    raise SystemExit(main())
