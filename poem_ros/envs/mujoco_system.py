"""
A MuJoCo model as a System.

The state is the qpos and qvel of its joints by name (``system.joints``, or every joint in model
order), the action its actuators' ctrl.

``system.model`` names an MJCF file (or a URDF MuJoCo reads); ``system.task`` gives the reward and
the ground truth. The task ``inverted-double-pendulum`` is gymnasium's InvertedDoublePendulum-v5
(its model when ``system.model`` is empty, five physics steps a control step, its reward and
termination, its seeded starts), so a policy judged here scores what it scores in gymnasium's own
env; ``half-cheetah``, ``hopper`` and ``walker2d`` are gymnasium's v5 locomotion tasks the same way
(envs/locomotion.py; the root's position along the ground is left out of the model, as gymnasium's
observation leaves it out); ``quadratic`` takes the robot reward (``system.reward_*``) on any
model. One control step is ``mj_step`` over ``frame_skip`` physics steps in MuJoCo's C code; a
batch steps its rows in turn on one MjData, each from a fresh reset (closed-loop rollouts keep one
MjData per episode, as gymnasium does).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, ClassVar, TYPE_CHECKING

import numpy as np
from poem_ros.core.dataset import Transitions
from poem_ros.envs.base import System
from poem_ros.envs.behaviours import random_policy
from poem_ros.envs.locomotion import gym_reset, LOCOMOTION, Locomotion, ROOT_JOINTS
from poem_ros.envs.mujoco_expert import lqr_balance, task_lqr
from poem_ros.envs.robot import robot_reward, RobotParams
from poem_ros.envs.settings import SystemSections
from poem_ros.errors import ConfigError

if TYPE_CHECKING:
    from poem_ros.envs.base import Policy
    from poem_ros.envs.settings import SystemSettings

__all__ = ['MujocoParams', 'MujocoSystem', 'mujoco_system', 'shipped_models', 'MODELS_DIR']

_IDP_MODEL = 'inverted_double_pendulum.xml'
_IDP_NOISE = 0.1
_IDP_ALIVE = 10.0
_SCALAR_JOINTS = (2, 3)  # mjJNT_SLIDE, mjJNT_HINGE: one qpos and one qvel each


@dataclass(frozen=True, eq=False)
class MujocoParams:
    """The compiled model, its joints' addresses and the task."""

    path: str
    task: str
    frame_skip: int
    model: Any
    joints: tuple[str, ...]
    qpos_at: np.ndarray
    qvel_at: np.ndarray
    hinge_free: tuple[int, ...]
    quadratic: RobotParams | None
    tip_site: int = -1
    data: Any = field(default=None, repr=False)

    @property
    def dt(self) -> float:
        """Seconds per control step."""
        return float(self.model.opt.timestep) * self.frame_skip


MODELS_DIR = Path(__file__).parent / 'models'
"""The MJCF models the package ships: the arms of the robot suite."""


def shipped_models() -> list[str]:
    """Return the names of the shipped models (what ``system.model`` may name without a path)."""
    return sorted(p.stem for p in MODELS_DIR.glob('*.xml'))


def _model_path(sysc: SystemSettings) -> Path:
    """system.model, or gymnasium's own file of the task when empty."""
    name = sysc.model
    if name:
        p = Path(name).expanduser()
        if p.is_file():
            return p
        shipped = MODELS_DIR / f'{name}.xml'
        if shipped.is_file():
            return shipped
        raise ConfigError(
            f'system.model {name} is not a file (an MJCF, or a URDF MuJoCo reads) nor a model'
            f" the package ships ({', '.join(shipped_models())})"
        )
    task = sysc.task
    if task != 'inverted-double-pendulum' and task not in LOCOMOTION:
        raise ConfigError(
            'system mujoco needs system.model: an MJCF file (or a URDF MuJoCo reads)'
        )
    import gymnasium  # its mujoco package imports a renderer; the model file is all that is needed
    xml = LOCOMOTION[task].xml if task in LOCOMOTION else _IDP_MODEL
    return Path(gymnasium.__file__).parent / 'envs' / 'mujoco' / 'assets' / xml


def _load(path: Path) -> Any:
    """Return the compiled MjModel, or a ConfigError saying why not."""
    import mujoco  # the optional extra poem_ros[mujoco], loaded where a model is used
    try:
        return mujoco.MjModel.from_xml_path(str(path))
    except ValueError as exc:
        raise ConfigError(
            f'MuJoCo cannot load system.model {path}: {str(exc).splitlines()[0]}'
        ) from None


def _selected(sysc: SystemSettings, model: Any, scalar: list[int], path: Path) -> list[int]:
    """
    Return the joints of the state: system.joints by name, in that order, or every joint.

    Joints left out stay in the physics at their qpos0 and out of the state and the reward.
    """
    wanted = tuple(sysc.joints)
    if not wanted:
        return scalar
    by_name = {model.joint(j).name: j for j in scalar}
    unknown = [n for n in wanted if n not in by_name]
    if unknown:
        raise ConfigError(
            f'system.joints names {unknown}, which {path} does not have as slide or hinge joints'
            f' (those it has: {list(by_name)})'
        )
    if len(set(wanted)) != len(wanted):
        raise ConfigError(f'system.joints names a joint twice: {list(wanted)}')
    return [by_name[n] for n in wanted]


def mujoco_params(sysc: SystemSettings) -> MujocoParams:
    """Load the model and find its joints (system.joints, or every slide and hinge in order)."""
    import mujoco  # the optional extra poem_ros[mujoco], loaded where a model is used
    path = _model_path(sysc)
    model = _load(path)
    scalar = [j for j in range(model.njnt) if int(model.jnt_type[j]) in _SCALAR_JOINTS]
    if len(scalar) != model.njnt and not sysc.joints:
        raise ConfigError(
            f'system.model {path} has ball or free joints; the state holds slide and hinge joints'
            ' only (name them in system.joints to leave the others out)'
        )
    if model.nu < 1:
        raise ConfigError(f'system.model {path} has no actuator to command')
    scalar = _selected(sysc, model, scalar, path)
    names = tuple(model.joint(j).name for j in scalar)
    free = tuple(
        k for k, j in enumerate(scalar) if int(model.jnt_type[j]) == 3 and not model.jnt_limited[j]
    )
    quadratic = None
    if sysc.task == 'quadratic':
        quadratic = RobotParams.for_joints(
            sysc, names, tuple(names[k] for k in free), action_dim=int(model.nu)
        )
    tip = -1
    if sysc.task == 'inverted-double-pendulum':
        tip = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, 'tip')
        if tip < 0 or names != ('slider', 'hinge', 'hinge2'):
            raise ConfigError(
                'task inverted-double-pendulum needs its model (joints slider, hinge, hinge2 and'
                f' a site tip); {path} has joints {list(names)}'
            )
    _check_locomotion(sysc.task, names, path)
    return MujocoParams(
        str(path),
        sysc.task,
        int(sysc.frame_skip),
        model,
        names,
        model.jnt_qposadr[scalar].astype(np.intp),
        model.jnt_dofadr[scalar].astype(np.intp),
        free,
        quadratic,
        tip,
        mujoco.MjData(model),
    )


def _check_locomotion(task: str, names: tuple[str, ...], path: Path) -> None:
    """Refuse a locomotion task on a model whose state does not start with the planar root."""
    if task in LOCOMOTION and names[:3] != ROOT_JOINTS:
        raise ConfigError(
            f'task {task} needs a state that starts with the root joints {list(ROOT_JOINTS)} (its'
            f' reward is the progress of rootx, its health rootz and rooty); {path} gives'
            f' {list(names[:3])}'
        )


@dataclass(frozen=True, eq=False)
class MujocoSystem(System):
    """
    A MuJoCo model stepped ``frame_skip`` physics steps per action.

    Ground truth by rollouts in the model.
    """

    name: ClassVar[str] = 'mujoco'
    state_fields: ClassVar[tuple[str, ...]] = ('position', 'velocity')
    score_is_return: ClassVar[bool] = True

    @property
    def joints(self) -> tuple[str, ...]:
        """Return the model's joint names, in model order."""
        return self.params.joints

    @property
    def action_names(self) -> tuple[str, ...]:
        """Return the model's actuator names (``actuator_i`` where one has none), in ctrl order."""
        model = self.params.model
        return tuple(model.actuator(i).name or f'actuator_{i}' for i in range(model.nu))

    @property
    def angles(self) -> tuple[int, ...]:  # type: ignore[override]
        """Hinge joints without limits: angles in the model's representation."""
        return self.params.hinge_free

    @property
    def translations(self) -> tuple[int, ...]:  # type: ignore[override]
        """Return a locomotion task's rootx position: neither reward nor physics depend on it."""
        return (0,) if self.locomotion is not None else ()

    @property
    def locomotion(self) -> Locomotion | None:
        """Return the gymnasium locomotion task, or None."""
        return LOCOMOTION.get(self.params.task)

    def _set(self, data: Any, state: np.ndarray) -> None:
        """Put a raw state (positions then velocities) into an MjData."""
        n = len(self.params.joints)
        data.qpos[self.params.qpos_at] = state[:n]
        data.qvel[self.params.qvel_at] = state[n:]

    def _get(self, data: Any) -> np.ndarray:
        """Return the raw state an MjData holds."""
        return np.concatenate([data.qpos[self.params.qpos_at], data.qvel[self.params.qvel_at]])

    def _advance(self, data: Any, action: np.ndarray) -> tuple[np.ndarray, float, bool]:
        """One control step of one MjData: (state reached, reward, terminated)."""
        import mujoco  # the optional extra poem_ros[mujoco], loaded where a model is used
        p = self.params
        x_before = float(data.qpos[0])
        data.ctrl[:] = action
        mujoco.mj_step(p.model, data, nstep=p.frame_skip)
        state = self._get(data)
        if self.locomotion is not None:
            reward, terminated = self.locomotion.reward(data, x_before, action, p.dt)
            return state, reward, terminated
        if p.task == 'inverted-double-pendulum':
            x, _, y = data.site_xpos[p.tip_site]
            terminated = bool(y <= 1)
            v1, v2 = data.qvel[1:3]
            reward = (_IDP_ALIVE * (not terminated) - (0.01 * x ** 2 + (y - 2) ** 2)
                      - (1e-3 * v1 ** 2 + 5e-3 * v2 ** 2))
            return state, float(reward), terminated
        return state, float(self._quadratic(state[None], action[None])[0]), False

    def _quadratic(self, states: np.ndarray, actions: np.ndarray) -> np.ndarray:
        """Return the robot reward of the quadratic task."""
        return robot_reward(self.params.quadratic, states, actions)

    def step(self, states: np.ndarray, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """
        Each row from its own fresh MjData.

        The state set, the clipped action applied for frame_skip steps.
        """
        return self.advance(states, actions)[:2]

    def advance(
        self, states: np.ndarray, actions: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """
        :meth:`step` and, for inverted-double-pendulum, whether the pole fell.

        The tip at or below 1 m.
        """
        import mujoco  # the optional extra poem_ros[mujoco], loaded where a model is used
        p = self.params
        x = np.asarray(states, np.float64).reshape(-1, self.state_dim)
        u = self.clip_actions(actions)
        nxt, rewards, ended = (
            np.empty_like(x),
            np.empty(x.shape[0]),
            np.zeros(x.shape[0], dtype=bool),
        )
        for i in range(x.shape[0]):
            mujoco.mj_resetData(p.model, p.data)
            self._set(p.data, x[i])
            nxt[i], rewards[i], ended[i] = self._advance(p.data, u[i])
        return nxt, rewards, ended

    def score(self) -> str:
        """Return the mean return of gymnasium-seeded episodes of evaluate.gym_steps steps."""
        return f'gym_mean_{self.sections.evaluate.gym_steps}'

    def starts(self, count: int) -> np.ndarray:
        """
        Return the episode starts.

        Gymnasium's reset of the task seeded 0 … count-1 (gymnasium's tasks: :meth:`reset_draw`),
        or draws from initial_state's box for other tasks.
        """
        if self.gym_task:
            from gymnasium.utils import seeding  # gymnasium's own seeding, as its env resets
            return np.stack([self.reset_draw(seeding.np_random(i)[0]) for i in range(count)])
        low, high = self.start_box()
        return np.random.default_rng(0).uniform(low, high, size=(count, self.state_dim))

    @property
    def gym_task(self) -> bool:
        """Whether the task is one of gymnasium's (its reset noise, its seeded starts)."""
        return self.params.task == 'inverted-double-pendulum' or self.locomotion is not None

    def reset_draw(self, rng: np.random.Generator) -> np.ndarray:
        """
        Return one start of gymnasium's reset_model of the task, drawn from ``rng``.

        InvertedDoublePendulum: qpos0 ± 0.1 uniform, qvel N(0, 0.1²); the locomotion tasks: their
        own noise (envs/locomotion.py).
        """
        p, spec = self.params, self.locomotion
        noise, normal = (
            (spec.reset_noise, spec.normal_velocity_noise) if spec else (_IDP_NOISE, True)
        )
        full = gym_reset(rng, p.model.qpos0, p.model.nv, noise, normal)
        return np.concatenate([full[:p.model.nq][p.qpos_at], full[p.model.nq:][p.qvel_at]])

    def rollouts(self, policy: Policy, starts: np.ndarray, steps: int) -> dict[str, np.ndarray]:
        """
        Closed-loop episodes, one MjData each kept across steps (as gymnasium keeps its own).

        Rewards (n, steps), zero after an episode terminated, and the step count of each episode.
        """
        path = self._paths(policy, starts, steps)
        return {'rewards': path['rewards'], 'lengths': path['lengths']}

    def recorded(self, policy: Policy, starts: np.ndarray, steps: int, first: int = 0
                 ) -> Transitions:
        """
        Return the transitions of :meth:`rollouts` as a log: episodes numbered from ``first``.

        An episode that ran all ``steps`` is truncated there, one that fell terminated.
        """
        path = self._paths(policy, starts, steps)
        n, lengths = len(starts), path['lengths']
        keep = np.arange(steps)[None, :] < lengths[:, None]
        truncated = np.zeros((n, steps), dtype=bool)
        truncated[np.arange(n), lengths - 1] = ~path['terminated'][np.arange(n), lengths - 1]
        return Transitions(path['states'][:, :-1][keep], path['actions'][keep],
                           path['rewards'][keep], path['states'][:, 1:][keep],
                           path['terminated'][keep], truncated[keep],
                           np.repeat(np.arange(first, first + n), lengths))

    def _paths(self, policy: Policy, starts: np.ndarray, steps: int) -> dict[str, np.ndarray]:
        """Step every episode until it terminates or ``steps`` ran: states (n, steps + 1, ds)."""
        import mujoco  # the optional extra poem_ros[mujoco], loaded where a model is used
        p = self.params
        datas = [mujoco.MjData(p.model) for _ in range(len(starts))]
        for d, s in zip(datas, starts):
            self._set(d, s)
            mujoco.mj_forward(p.model, d)
        n = len(starts)
        states = np.zeros((n, steps + 1, self.state_dim))
        states[:, 0] = starts
        actions = np.zeros((n, steps, self.action_dim))
        rewards = np.zeros((n, steps))
        terminated = np.zeros((n, steps), dtype=bool)
        alive = np.ones(n, dtype=bool)
        lengths = np.zeros(n, dtype=np.int64)
        for t in range(steps):
            live = np.flatnonzero(alive)
            if not live.size:
                break
            u = self.clip_actions(policy(states[live, t]))
            actions[live, t] = u
            for j, i in enumerate(live):
                states[i, t + 1], rewards[i, t], terminated[i, t] = self._advance(datas[i], u[j])
                lengths[i] += 1
                alive[i] = not terminated[i, t]
        return {'states': states, 'actions': actions, 'rewards': rewards,
                'terminated': terminated, 'lengths': lengths}

    def judged_episodes(self) -> tuple[np.ndarray, int]:
        """Return the gymnasium-seeded starts of :meth:`evaluate`, evaluate.gym_steps each."""
        ev = self.sections.evaluate
        return self.starts(ev.gym_episodes), ev.gym_steps

    def collect_box(self) -> tuple[np.ndarray, np.ndarray]:
        """Return the start box: a pole started anywhere in the state box has fallen already."""
        return self.start_box()

    def evaluate(self, policy: Policy) -> dict[str, Any]:
        """
        Return the mean return and steps survived of gymnasium episodes.

        evaluate.gym_episodes episodes of at most evaluate.gym_steps steps; ``discounted_return``
        is their mean Σ γᵗ rₜ (γ the config's gamma): the quantity Ĵ estimates, on these starts.
        """
        ev = self.sections.evaluate
        starts = self.starts(ev.gym_episodes)
        out = self.rollouts(policy, starts, ev.gym_steps)
        returns = out['rewards'].sum(axis=1)
        discount = float(self.sections.gamma) ** np.arange(out['rewards'].shape[1])
        result = {self.score(): float(returns.mean()), 'returns': returns.tolist(),
                  'mean_length': float(out['lengths'].mean()),
                  'discounted_return': float((out['rewards'] @ discount).mean())}
        if self.locomotion is not None:
            result.update(self._normalised(float(returns.mean()), starts, ev.gym_steps))
        return result

    def _normalised(self, mean: float, starts: np.ndarray, steps: int) -> dict[str, float]:
        """
        D4RL's normalised score of a mean return, and the random reference measured here.

        The uniform random policy (seed 0) on the same starts: 0 on the score against it.
        """
        spec = self.locomotion
        random = self.rollouts(random_policy(self, np.random.default_rng(0), 1.0), starts, steps)
        here = float(random['rewards'].sum(axis=1).mean())
        return {'d4rl_score': float(spec.normalised(mean)), 'random_return_here': here,
                'd4rl_random': spec.d4rl_random, 'd4rl_expert': spec.d4rl_expert}

    def true_values(self, policy: Policy, states: np.ndarray) -> np.ndarray:
        """Discounted returns of closed-loop rollouts of evaluate.value_horizon steps."""
        rewards = self.rollouts(policy, states, self.sections.evaluate.value_horizon)['rewards']
        return rewards @ (self.sections.gamma ** np.arange(rewards.shape[1]))

    def true_gradient(self, gain: np.ndarray, s0: np.ndarray) -> np.ndarray | None:
        """Not built for MuJoCo models (poem gradcheck runs on the pendulum and the LQR)."""
        raise ConfigError(
            'poem gradcheck needs a closed-form or finite-difference truth; it runs on the'
            ' pendulum and the LQR, not on MuJoCo models'
        )

    def start_box(self) -> tuple[np.ndarray, np.ndarray]:
        """
        data.initial_low/high where they fit the model, else qpos0 ± 0.1 and qvel ± 0.1.

        gymnasium's reset.
        """
        n = len(self.params.joints)
        if len(self.sections.data.initial_low) == self.state_dim:
            return super().start_box()
        centre = np.concatenate([self.params.model.qpos0[self.params.qpos_at], np.zeros(n)])
        noise = self.locomotion.reset_noise if self.locomotion is not None else _IDP_NOISE
        return centre - noise, centre + noise

    def state_box(self) -> tuple[np.ndarray, np.ndarray]:
        """Joint ranges where limited (hinges ±π, slides ±1 where not), velocities ±10."""
        p = self.params
        joint = np.searchsorted(p.model.jnt_qposadr, p.qpos_at)
        rng = p.model.jnt_range[joint]
        limited = p.model.jnt_limited[joint].astype(bool)
        default = np.where(p.model.jnt_type[joint] == 3, np.pi, 1.0)
        low = np.where(limited, rng[:, 0], -default)
        high = np.where(limited, rng[:, 1], default)
        n = len(p.joints)
        return np.concatenate([low, np.full(n, -10.0)]), np.concatenate([high, np.full(n, 10.0)])

    def swing_up_policy(self) -> Policy:
        """
        Return the scripted expert: an LQR from MuJoCo's finite-difference linearisation.

        The quadratic task's: to system.reward_target with its Q and R; the inverted double
        pendulum's: a balance about qpos0.
        """
        return task_lqr(self) if self.params.quadratic is not None else lqr_balance(self)


def mujoco_system(sysc: SystemSettings, sections: SystemSections | None = None) -> MujocoSystem:
    """
    Return the MuJoCo system of the ``system`` section: actions within the actuators' ctrlrange.

    Unbounded where not limited; ``sections``: what it answers with (µ0, the ground truth's
    protocol).
    """
    p = mujoco_params(sysc)
    if abs(sysc.dt - p.dt) > 1e-9:
        raise ConfigError(
            f'system.dt is {sysc.dt:g} s but the model steps {p.dt:g} s a control step'
            f' (system.frame_skip {p.frame_skip} × timestep {p.model.opt.timestep:g}): set'
            f' system.dt {p.dt:g}'
        )
    limited = p.model.actuator_ctrllimited.astype(bool)
    rng = p.model.actuator_ctrlrange
    low = np.where(limited, rng[:, 0], -np.inf)
    high = np.where(limited, rng[:, 1], np.inf)
    return MujocoSystem(2 * len(p.joints), int(p.model.nu), low, high, p,
                        sections or SystemSections(sysc))
