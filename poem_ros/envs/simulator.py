"""
Episodes of one system, one step at a time: what the sim node runs, without ROS.

The node only moves messages; starting, stepping, checking commands, ending episodes and logging
the transitions it computed all happen here, so tests drive it directly.
"""

from __future__ import annotations

from dataclasses import dataclass, field
import itertools
from pathlib import Path
from typing import Any

import numpy as np
from poem_ros.atomic import atomic_path
from poem_ros.core.dataset import COLUMNS, Transitions
from poem_ros.envs.base import System

__all__ = ['Step', 'EpisodeSim', 'check_command', 'start_sampler']


@dataclass(frozen=True)
class Step:
    """What one step produced: the reached state, the action applied, reward, end flags."""

    state: np.ndarray
    action: np.ndarray
    reward: float
    terminated: bool
    truncated: bool

    @property
    def done(self) -> bool:
        """Whether the episode ended with this step."""
        return self.terminated or self.truncated


def check_command(
    values: np.ndarray | list[float], system: System
) -> tuple[np.ndarray | None, str]:
    """
    Return a command as the applied action (clamped to the limits).

    Or None and why it was refused.

    Like ros2_control's forward command controller, a command of the wrong length is refused; so is
    one holding NaN or inf.
    """
    a = np.asarray(values, dtype=np.float64).reshape(-1)
    if a.size != system.action_dim:
        return None, f'command has {a.size} value(s), the system takes {system.action_dim}'
    if not np.all(np.isfinite(a)):
        return None, f'command holds NaN or inf: {a.tolist()}'
    return system.clip_actions(a)[0], ''


def start_sampler(system: System, rng: np.random.Generator):
    """
    Episode-start states: 'fixed' cycles through the system's initial_state.value.

    'uniform' draws from its box, 'data' draws from the generators' start box
    (data.initial_low/high; a MuJoCo task's own where those do not fit the model).
    """
    init = system.sections.initial_state
    ds = system.state_dim
    if init.kind == 'fixed':
        points = np.asarray(init.value, np.float64).reshape(-1, ds)
        counter = itertools.count()
        return lambda: points[next(counter) % len(points)].copy()
    if init.kind == 'uniform':
        low, high = np.asarray(init.low, np.float64), np.asarray(init.high, np.float64)
    else:
        low, high = system.start_box()
    return lambda: rng.uniform(low, high)


@dataclass
class _Log:
    """The transitions computed so far, as growing lists (one row per step)."""

    rows: dict[str, list[Any]] = field(default_factory=lambda: {k: [] for k in COLUMNS})

    def add(self, s: np.ndarray, step: Step, episode: int) -> None:
        """Append one transition."""
        for key, value in (('states', s), ('actions', step.action), ('rewards', step.reward),
                           ('next_states', step.state), ('terminated', step.terminated),
                           ('truncated', step.truncated), ('episodes', episode)):
            self.rows[key].append(value)


class EpisodeSim:
    """
    A system run as episodes of its ``system.episode_steps`` steps.

    :param system: the system, built from its sections (µ0 in its initial_state).
    :param seed: sim.seed, of the episode starts.
    :param terminate_above: sim.terminate_above.
    :param log: keep every transition for :meth:`transitions` / :meth:`save_log`.
    """

    def __init__(self, system: System, seed: int, terminate_above: float,
                 log: bool = False) -> None:
        """Take the system and seed the start sampler; no episode runs yet."""
        self.system = system
        self.system.check_simulator()
        self.steps_per_episode = int(system.sections.system.episode_steps)
        self.dt = float(system.sections.system.dt)
        self.terminate_above = float(terminate_above)
        self._next_start = start_sampler(self.system, np.random.default_rng(int(seed)))
        self.episode = -1
        self.step_in_episode = 0
        self.total_steps = 0
        self.state: np.ndarray | None = None
        self._log = _Log() if log else None

    @property
    def running(self) -> bool:
        """Whether an episode is in progress (started and not ended)."""
        return self.state is not None

    def time_ns(self) -> int:
        """
        Sim time of the current state.

        Steps taken so far times dt, plus a nanosecond per episode begun after the first, so an
        episode's first state never shares the stamp of the previous one's last (a lock-step
        command names the state it answers by its stamp).
        """
        return round(self.total_steps * self.dt * 1e9) + max(self.episode, 0)

    def reset(self) -> np.ndarray:
        """Start the next episode; returns its first state."""
        self.episode += 1
        self.step_in_episode = 0
        self.state = self._next_start()
        return self.state.copy()

    def end(self) -> None:
        """
        Stop the current episode without a step (e.g. a reset request).

        The log marks its last transition truncated.
        """
        if self._log is not None and self.step_in_episode and self._log.rows['episodes']:
            if not self._log.rows['terminated'][-1]:
                self._log.rows['truncated'][-1] = True
        self.state = None

    def step(self, action: np.ndarray) -> Step:
        """Apply an already checked action for one step."""
        if self.state is None:
            raise RuntimeError('no episode is running; call reset() first')
        s = self.state
        nxt, reward, ended = self.system.advance(
            s.reshape(1, -1), np.asarray(action, np.float64).reshape(1, -1)
        )
        nxt = nxt[0]
        self.step_in_episode += 1
        self.total_steps += 1
        terminated = bool(
            ended[0] or (self.terminate_above > 0.0 and np.linalg.norm(nxt) > self.terminate_above)
        )
        truncated = not terminated and self.step_in_episode >= self.steps_per_episode
        out = Step(
            nxt.copy(),
            self.system.clip_actions(action)[0],
            float(reward[0]),
            terminated,
            truncated,
        )
        if self._log is not None:
            self._log.add(s.copy(), out, self.episode)
        self.state = None if out.done else nxt
        return out

    def transitions(self) -> Transitions:
        """Every transition computed so far (needs ``log=True``)."""
        if self._log is None:
            raise RuntimeError('this EpisodeSim keeps no log (log=False)')
        r = self._log.rows
        ds, da = self.system.state_dim, self.system.action_dim
        return Transitions(
            np.reshape(r['states'], (-1, ds)),
            np.reshape(r['actions'], (-1, da)),
            np.asarray(r['rewards'], np.float64),
            np.reshape(r['next_states'], (-1, ds)),
            np.asarray(r['terminated'], bool),
            np.asarray(r['truncated'], bool),
            np.asarray(r['episodes'], np.int64),
        )

    def save_log(self, path: str | Path) -> None:
        """Write the log as .npz (the arrays of Transitions), atomically (temp file + rename)."""
        with atomic_path(path, suffix='.npz') as tmp:
            self.transitions().to_npz(str(tmp))
