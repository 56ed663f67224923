"""The `sim` node: the pendulum or the LQR over topics, in real time or in lock step.

Publishes, per step and in this order, ``<ns>/reward`` (of the step), ``<ns>/joint_states``
(stamped with sim time, effort = the applied action, empty on an episode's first state) and, at
an episode's start or end, ``<ns>/episode`` ``[id, event]``. Subscribes
``<ns>/effort_controller/commands``: zero-order hold, clamped to the limits, a wrong length or a
NaN refused with a throttled warning. ``sim.mode: realtime`` steps on a timer at 1/dt (wall clock,
or the ROS clock with ``sim.clock: ros``); ``lockstep`` steps as soon as the command answering
the last state arrives (or after ``sim.lockstep_timeout``, holding the last command). A command
names the state it answers by its stamp (its layout's ``answers:SEC.NANOSEC`` label, which the
behaviour and the policy server set): late answers, second answers and, with several commanders,
untagged commands are counted and not applied. Stamps advance a nanosecond per episode, so an
episode's first state never shares the previous one's last stamp.

    sim --ros-args --params-file config/pendulum.yaml -p sim.mode:=lockstep
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rosgraph_msgs.msg import Clock as ClockMsg
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64, Float64MultiArray, Int64MultiArray
from std_srvs.srv import Trigger

from poem_ros.bags.layout import EpisodeEvent, joint_state_fields, state_spec, topic_names
from poem_ros.envs.simulator import EpisodeSim, Step, check_command
from poem_ros.nodes.runtime import NODE_OPTIONS, PUBLISHER_DEPTH, answered, config_from_node, reliable, run_node, stamp

__all__ = ['SimNode', 'main']


class SimNode(Node):
    """Runs :class:`EpisodeSim` and moves its states, rewards and commands over topics."""

    def __init__(self, **kwargs: Any) -> None:
        """Read the config from parameters; publishers, the command subscription, the reset service."""
        super().__init__(kwargs.pop('node_name', 'sim'), **NODE_OPTIONS, **kwargs)
        self.cfg = config_from_node(self)
        self.opts = self.cfg.sim
        self.sim = EpisodeSim(self.cfg, log=bool(self.opts.transition_log))
        self.spec = state_spec(self.cfg)
        self.topics = topic_names(self.cfg)
        self.lockstep = self.opts.mode == 'lockstep'
        self.finished = False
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
        self._wait_since = time.monotonic()
        # A deep publisher history: a subscriber that lags (a recorder on a loaded machine, while lock step runs
        # hundreds of steps a second) is still sent every step; a controller's own shallow queue keeps only the newest.
        self.pub_state = self.create_publisher(JointState, self.topics.joint_states, reliable(PUBLISHER_DEPTH))
        self.pub_reward = self.create_publisher(Float64, self.topics.reward, reliable(PUBLISHER_DEPTH))
        self.pub_episode = self.create_publisher(Int64MultiArray, self.topics.episode, reliable(PUBLISHER_DEPTH))
        self.pub_clock = self.create_publisher(ClockMsg, '/clock', reliable()) if self.opts.publish_clock else None
        self.create_subscription(Float64MultiArray, self.topics.commands, self._on_command, reliable())
        self.create_service(Trigger, '~/reset', self._on_reset)
        dt = float(self.cfg.system.dt)
        if self.lockstep:
            self.create_timer(min(0.05, self.opts.lockstep_timeout / 4), self._lockstep_tick,
                              clock=Clock(clock_type=ClockType.STEADY_TIME))
        else:
            clock = None if self.opts.clock == 'ros' else Clock(clock_type=ClockType.STEADY_TIME)
            self.create_timer(dt, self._realtime_tick, clock=clock)
        self.get_logger().info(
            f"{self.sim.system.name} on {self.topics.namespace}, {self.opts.mode}, dt {dt} s, "
            f"{self.sim.steps_per_episode} steps per episode, "
            f"{self.opts.episodes or 'unlimited'} episode(s), seed {self.opts.seed}")

    def _ready(self) -> bool:
        """Whether enough subscribers (and, in lock step, a commander) are matched to start."""
        if self._started:
            return True
        subs = self.count_subscribers(self.topics.joint_states)
        commander = not self.lockstep or self.count_publishers(self.topics.commands) > 0
        if subs >= self.opts.min_subscribers and commander:
            self._started = True
            return True
        waited = time.monotonic() - self._wait_since
        if self.opts.start_timeout > 0.0 and waited > self.opts.start_timeout:
            self.get_logger().error(f'gave up after {waited:.1f} s waiting for {self.opts.min_subscribers} '
                                    f'subscriber(s) of {self.topics.joint_states} (have {subs}) and a '
                                    f'commander on {self.topics.commands}')
            self.finished = True
        return False

    def _on_command(self, msg: Float64MultiArray) -> None:
        """Keep a valid command (zero-order hold). In lock step the first command tagged with the awaited state's
        stamp is applied; one tagged with another state's (late), a second answer, and an untagged command once
        tagged answers come or while more than one commander is matched, are not."""
        action, why = check_command(msg.data, self.sim.system)
        if action is None:
            self.rejected += 1
            self.get_logger().warning(f'{why} on {self.topics.commands} (refused; {self.rejected} so far)',
                                      throttle_duration_sec=2.0)
            return
        if self.lockstep and not self._pairs(answered(msg)):
            return
        self._command = action
        if self.lockstep and self._awaiting_since is not None:
            self._awaiting_since = None
            self._advance()

    def _pairs(self, answers: int | None) -> bool:
        """Whether a lock-step command answers the state awaited; counts and says why when not."""
        if answers is None:
            if not self._tagged and self.count_publishers(self.topics.commands) <= 1:
                return True  # one commander that does not tag (ros2 topic pub, a foreign controller): zero-order hold
        else:
            self._tagged = True
            if answers == self._last_stamp and self._awaiting_since is not None:
                return True
        self.unpaired += 1
        what = ('an untagged command (another commander?) for' if answers is None else
                'a second answer to' if answers == self._last_stamp else 'an answer to another state than')
        self.get_logger().warning(f'{what} the last state on {self.topics.commands}: not applied ({self.unpaired} '
                                  'so far; more than one commander?)', throttle_duration_sec=2.0)
        return False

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
        if self.pub_clock is not None:
            self.pub_clock.publish(ClockMsg(clock=stamp(t)))

    def _publish_event(self, event: EpisodeEvent) -> None:
        """``[episode id, event]`` on the episode topic."""
        self.pub_episode.publish(Int64MultiArray(data=[self.sim.episode, int(event)]))

    def _begin_episode(self) -> None:
        """Start an episode, or finish when the configured number has run."""
        if self.opts.episodes and self.sim.episode + 1 >= self.opts.episodes:
            self.finished = True
            self.get_logger().info(f'{self.opts.episodes} episode(s) done ({self.sim.total_steps} steps, '
                                   f'{self.rejected} command(s) refused, {self.timeouts} lock-step timeout(s), '
                                   f'{self.unpaired} command(s) not answering the awaited state)')
            return
        state = self.sim.reset()
        self._command = np.zeros(self.sim.system.action_dim)
        self._publish_state(state, np.empty(0))
        self._publish_event(EpisodeEvent.START)
        self._await()

    def _publish_step(self, step: Step) -> None:
        """Reward, then the reached state, then the end event if the episode ended."""
        self.pub_reward.publish(Float64(data=step.reward))
        self._publish_state(step.state, step.action)
        if step.done:
            self._publish_event(EpisodeEvent.TERMINATED if step.terminated else EpisodeEvent.TRUNCATED)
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
        if not self.sim.running and not self._ending and self._awaiting_since is None:
            self._begin_episode()
            return
        if self._awaiting_since is not None and time.monotonic() - self._awaiting_since > self.opts.lockstep_timeout:
            self.timeouts += 1
            self.get_logger().warning(f'no command within {self.opts.lockstep_timeout} s on {self.topics.commands}; '
                                      f'stepping with the last one ({self.timeouts} timeout(s))',
                                      throttle_duration_sec=2.0)
            self._awaiting_since = None
            self._advance()

    def _realtime_tick(self) -> None:
        """One step per period with the latest command; a new episode after one ends."""
        if self.finished or not self._ready():
            return
        if not self.sim.running:
            self._ending = False
            self._begin_episode()
            return
        self._advance()


def main(args: list[str] | None = None) -> int:
    """Console script ``sim``."""
    return run_node(SimNode, args, __doc__)


if __name__ == '__main__':
    raise SystemExit(main())
