"""
Gymnasium's v5 locomotion tasks (HalfCheetah, Hopper, Walker2d) as MuJoCo tasks.

Each is its gymnasium file, frame skip, reward (forward progress of the root over the step minus
the control cost, plus the healthy bonus), termination (leaving the healthy range) and reset noise,
so a policy judged in :class:`~poem_ros.envs.mujoco_system.MujocoSystem` scores what it scores in
gymnasium's own env. Each task also holds D4RL's normalisation constants (``d4rl/infos.py``).
"""

from __future__ import annotations

from dataclasses import dataclass
import math
from typing import Any

import numpy as np

__all__ = ['Locomotion', 'LOCOMOTION', 'GYM_TASKS', 'ROOT_JOINTS', 'd4rl_score', 'gym_reset']

ROOT_JOINTS = ('rootx', 'rootz', 'rooty')
"""The planar floating base of every task: slide along the ground, slide up, hinge (pitch)."""


@dataclass(frozen=True)
class Locomotion:
    """One task: gymnasium's constants and D4RL's random and expert returns."""

    gym_id: str
    xml: str
    frame_skip: int
    ctrl_cost: float
    reset_noise: float
    normal_velocity_noise: bool
    healthy_z: tuple[float, float] | None
    healthy_angle: tuple[float, float]
    healthy_state: float | None
    d4rl_random: float
    d4rl_expert: float

    def reward(self, data: Any, x_before: float, action: np.ndarray, dt: float
               ) -> tuple[float, bool]:
        """Return (reward, terminated) of the step that moved the root from ``x_before``."""
        forward = (float(data.qpos[0]) - x_before) / dt
        cost = self.ctrl_cost * float(np.dot(action, action))
        if self.healthy_z is None:
            return forward - cost, False
        healthy = self.is_healthy(data.qpos, data.qvel)
        return forward + float(healthy) - cost, not healthy

    def is_healthy(self, qpos: np.ndarray, qvel: np.ndarray) -> bool:
        """Gymnasium's is_healthy: the root's height and pitch, and (Hopper) every other entry."""
        z, angle = float(qpos[1]), float(qpos[2])
        low_z, high_z = self.healthy_z or (-math.inf, math.inf)
        ok = low_z < z < high_z and self.healthy_angle[0] < angle < self.healthy_angle[1]
        if ok and self.healthy_state is not None:
            rest = np.concatenate([qpos[2:], qvel])
            ok = bool(np.all(np.abs(rest) < self.healthy_state))
        return ok

    def normalised(self, returns: np.ndarray | float) -> np.ndarray:
        """D4RL's score: 100 (R − R_random) / (R_expert − R_random)."""
        return d4rl_score(returns, self.d4rl_random, self.d4rl_expert)


def gym_reset(rng: np.random.Generator, qpos0: np.ndarray, nv: int, noise: float,
              normal_velocity: bool) -> np.ndarray:
    """
    Return gymnasium's reset_model draw from ``rng``: qpos then qvel.

    qpos0 ± noise uniform; qvel noise · N(0, 1) (HalfCheetah, InvertedDoublePendulum) or ± noise.
    """
    qpos = qpos0 + rng.uniform(low=-noise, high=noise, size=qpos0.size)
    if normal_velocity:
        qvel = noise * rng.standard_normal(nv)
    else:
        qvel = rng.uniform(low=-noise, high=noise, size=nv)
    return np.concatenate([qpos, qvel])


def d4rl_score(returns: Any, random: float, expert: float) -> np.ndarray:
    """Return 100 (R − random) / (expert − random): 0 a random policy, 100 the reference expert."""
    return 100.0 * (np.asarray(returns, dtype=np.float64) - random) / (expert - random)


LOCOMOTION: dict[str, Locomotion] = {
    'half-cheetah': Locomotion(
        'HalfCheetah-v5', 'half_cheetah.xml', 5, 0.1, 0.1, True, None, (-math.inf, math.inf),
        None, -280.178953, 12135.0,
    ),
    'hopper': Locomotion(
        'Hopper-v5', 'hopper.xml', 4, 1e-3, 5e-3, False, (0.7, math.inf), (-0.2, 0.2), 100.0,
        -20.272305, 3234.3,
    ),
    'walker2d': Locomotion(
        'Walker2d-v5', 'walker2d_v5.xml', 4, 1e-3, 5e-3, False, (0.8, 2.0), (-1.0, 1.0), None,
        1.629008, 4592.3,
    ),
}
"""``system.task`` → the task (D4RL's constants as ``d4rl/infos.py`` holds them)."""

GYM_TASKS = {spec.gym_id: task for task, spec in LOCOMOTION.items()}
"""Gymnasium's id → ``system.task`` (``poem generate gym ENV``)."""
