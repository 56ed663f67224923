"""Synthetic logged data for the thesis's experiments: behaviour episodes, the dataset suite."""

from __future__ import annotations

from dataclasses import replace
from typing import Any, Callable, Sequence, TYPE_CHECKING

import numpy as np
from poem_ros.core.dataset import Transitions
from poem_ros.envs.base import Policy, System
from poem_ros.envs.behaviours import behaviour_policy, noisy_linear_policy, random_policy
from poem_ros.envs.systems import make_system
from poem_ros.errors import UsageError

if TYPE_CHECKING:
    from poem_ros.envs.mujoco_system import MujocoSystem
    from poem_ros.envs.settings import BehaviorSettings, ReadsGeneration

__all__ = [
    'policy_episodes',
    'random_episodes',
    'noisy_linear_episodes',
    'generate',
    'mixed_episodes',
    'MIXED',
    'SUITE',
    'suite',
    'gym_log',
]


def _initial_states(system: System, episodes: int, rng: np.random.Generator,
                    initial_low: Any, initial_high: Any, initial_states: Any) -> np.ndarray:
    """Given start states (episodes, ds), or uniform draws in the [low, high] box."""
    if initial_states is not None:
        x0 = np.asarray(initial_states, dtype=np.float64).reshape(-1, system.state_dim)
        if x0.shape[0] != episodes:
            raise UsageError(f'{x0.shape[0]} initial states given for {episodes} episodes')
        return x0.copy()
    if initial_low is None or initial_high is None:
        raise UsageError('give initial_low and initial_high, or initial_states')
    low = np.asarray(initial_low, dtype=np.float64).reshape(-1)
    high = np.asarray(initial_high, dtype=np.float64).reshape(-1)
    if low.shape != (system.state_dim,) or high.shape != (system.state_dim,):
        raise UsageError(f'initial_low and initial_high need {system.state_dim} numbers each, '
                         f'got {low.size} and {high.size}')
    return rng.uniform(low, high, size=(episodes, system.state_dim))


def policy_episodes(system: System, policy: Policy, episodes: int, steps: int,
                    rng: np.random.Generator, initial_low: Any = None, initial_high: Any = None,
                    initial_states: Any = None) -> Transitions:
    """
    Run ``episodes`` parallel episodes of ``steps`` steps of ``policy``.

    The last step is truncated unless the system ended the episode earlier (terminated; nothing
    after it is stepped or kept).

    Actions are clipped to the system's limits before they are applied and logged, so the data
    record what the system really received.
    """
    if episodes < 1 or steps < 1:
        raise UsageError(f'need at least one episode and one step, got {episodes} x {steps}')
    x = _initial_states(system, episodes, rng, initial_low, initial_high, initial_states)
    ds, da = system.state_dim, system.action_dim
    states = np.empty((episodes, steps, ds))
    actions = np.empty((episodes, steps, da))
    rewards = np.empty((episodes, steps))
    next_states = np.empty((episodes, steps, ds))
    terminated = np.zeros((episodes, steps), dtype=bool)
    length = np.full(episodes, steps)
    for t in range(steps):
        rows = np.flatnonzero(length > t)
        if not rows.size:
            break
        u = system.clip_actions(policy(x[rows]))
        nxt, r, ended = system.advance(x[rows], u)
        states[rows, t], actions[rows, t], rewards[rows, t], next_states[rows, t] = (
            x[rows],
            u,
            r,
            nxt,
        )
        terminated[rows, t] = ended
        length[rows[ended]] = t + 1
        x[rows] = nxt
    keep = np.arange(steps)[None, :] < length[:, None]
    truncated = np.zeros((episodes, steps), dtype=bool)
    truncated[:, -1] = ~terminated[:, -1]
    return Transitions(
        states[keep],
        actions[keep],
        rewards[keep],
        next_states[keep],
        terminated[keep],
        truncated[keep],
        np.repeat(np.arange(episodes), length),
    )


def random_episodes(
    system: System,
    episodes: int,
    steps: int,
    rng: np.random.Generator,
    initial_low: Any,
    initial_high: Any,
    action_std: float = 1.0,
) -> Transitions:
    """Episodes of uniform random actions in the limits (N(0, action_std²) where unbounded)."""
    return policy_episodes(system, random_policy(system, rng, action_std), episodes, steps, rng,
                           initial_low, initial_high)


def noisy_linear_episodes(system: System, gain: np.ndarray, noise_std: float, episodes: int,
                          steps: int, rng: np.random.Generator, initial_low: Any,
                          initial_high: Any) -> Transitions:
    """Episodes of u = Kx + N(0, noise_std²) with K (da, ds): the LQR experiment's behaviour."""
    return policy_episodes(system, noisy_linear_policy(system, gain, noise_std, rng), episodes,
                           steps, rng, initial_low, initial_high)


def generate(setup: ReadsGeneration, grid: Sequence[int] | None = None,
             episodes: int | None = None, steps: int | None = None, behavior: str | None = None,
             seed: int | None = None) -> Transitions:
    """
    Generate data as ``poem generate`` does: the system's grid, or behaviour episodes.

    With ``grid`` (nθ, nω, na) the pendulum grid; else ``episodes`` × ``steps`` (default
    setup.data) of ``behavior`` (default setup.behavior.kind) from uniform starts in the system's
    start box. ``seed`` (default setup.data.seed) fixes the output exactly. ``setup``: a Setup,
    or anything holding the sections a system reads and ``behavior``.
    """
    system = make_system(setup)
    system.check_simulator()
    rng = np.random.default_rng(int(setup.data.seed if seed is None else seed))
    if grid is not None:
        return system.grid(tuple(grid))
    n_episodes = int(setup.data.episodes if episodes is None else episodes)
    n_steps = int(setup.data.steps if steps is None else steps)
    kind = behavior or setup.behavior.kind
    low, high = system.demo_box() if kind == 'noisy-energy' else system.start_box()
    x0 = rng.uniform(low, high, size=(n_episodes, system.state_dim))
    if kind == 'mixed':
        return mixed_episodes(setup.behavior, system, x0, n_steps, rng)
    policy = behaviour_policy(setup.behavior, system, rng, kind=behavior)
    return policy_episodes(system, policy, n_episodes, n_steps, rng, initial_states=x0)


MIXED = ('random', 'noisy-energy')
"""The behaviours of a 'mixed' dataset, in episode order: what a log of several people and programs
holds."""


def mixed_episodes(
    beh: BehaviorSettings, system: System, x0: np.ndarray, steps: int, rng: np.random.Generator
) -> Transitions:
    """
    Episodes split between the :data:`MIXED` behaviours (the first takes the odd one out).

    Numbered on as one log: random ones from ``x0``, demonstrations from as many draws in the
    system's demonstration box.
    """
    parts = np.array_split(np.arange(x0.shape[0]), len(MIXED))
    low, high = system.demo_box()
    starts = {'random': x0, 'noisy-energy': rng.uniform(low, high, size=x0.shape)}
    pieces = [
        policy_episodes(
            system,
            behaviour_policy(beh, system, rng, kind=kind),
            rows.size,
            steps,
            rng,
            initial_states=starts[kind][rows],
        )
        for kind, rows in zip(MIXED, parts)
        if rows.size
    ]
    return Transitions.concatenate(pieces)


SUITE: dict[str, dict[str, Any]] = {
    'grid-7500': {'grid': (50, 50, 3)},
    'grid-800': {'grid': (20, 20, 2)},
    'random-16000': {'episodes': 80, 'steps': 200, 'behavior': 'random'},
    'demos-8000': {'episodes': 40, 'steps': 200, 'behavior': 'noisy-energy'},
    'mixed-16000': {'episodes': 80, 'steps': 200, 'behavior': 'mixed'},
}
"""The pendulum datasets that stand for real logs (poem generate --suite): the thesis's grid,
NOPG's grid, random exploration, a person's noisy swing-up demonstrations, and a log of both
behaviours."""


def suite(setup: ReadsGeneration, seed: int) -> dict[str, Transitions]:
    """Every dataset of :data:`SUITE` for the pendulum of ``setup`` (each from ``seed``)."""
    if not make_system(setup).grid_data:
        raise UsageError(
            f"the dataset suite is the pendulum's; system {setup.system.name!r} has no grid or"
            ' swing-up (generate its episodes with --episodes/--steps/--behavior)'
        )
    return {name: generate(setup, seed=seed, **spec) for name, spec in SUITE.items()}


def gym_log(system: MujocoSystem, policy: Policy, transitions: int, steps: int,
            rng: np.random.Generator, progress: Callable[[int], None] | None = None
            ) -> Transitions:
    """
    Return ``transitions`` logged steps of ``policy``, as D4RL made its sets.

    Episodes start from the task's reset.

    Each episode runs ``steps`` steps or until it terminates; batches of episodes are stepped
    until the count is reached, and the last episode is cut there (truncated). ``progress`` gets
    the transitions logged so far.
    """
    if transitions < 1 or steps < 1:
        raise UsageError(f'need at least one transition and one step, got {transitions}, {steps}')
    parts: list[Transitions] = []
    done, episodes = 0, 0
    while done < transitions:
        mean_length = done / episodes if episodes else steps
        batch = int(np.clip(np.ceil((transitions - done) / mean_length), 1, 256))
        starts = np.stack([system.reset_draw(rng) for _ in range(batch)])
        part = system.recorded(policy, starts, steps, first=episodes)
        parts.append(part)
        done, episodes = done + len(part), episodes + batch
        if progress is not None:
            progress(min(done, transitions))
    data = Transitions.concatenate(parts)
    if len(data) == transitions:
        return data
    data = data.subset(np.arange(transitions))
    truncated = data.truncated.copy()
    truncated[-1] = not data.terminated[-1]
    return replace(data, truncated=truncated)
