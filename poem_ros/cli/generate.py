"""`poem generate`: simulate a dataset (or the pendulum suite) and write it as rosbag2 bags."""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
from poem_ros.bags import write_bag
from poem_ros.cli.common import load_config
from poem_ros.cli.options import EPISODES, grid, NOISE, SEED, STEPS, TRANSITIONS
from poem_ros.cli.progress import Progress
from poem_ros.envs.behaviours import random_policy
from poem_ros.envs.data_size import check_generated
from poem_ros.envs.generators import generate, gym_log, SUITE, suite
from poem_ros.envs.locomotion import GYM_TASKS
from poem_ros.envs.mujoco_system import MujocoSystem
from poem_ros.envs.settings import SYSTEMS
from poem_ros.envs.systems import make_system
from poem_ros.errors import ConfigError, UsageError
from poem_ros.settings import load_setup, packaged_config

if TYPE_CHECKING:
    from poem_ros.envs.base import Policy
    from poem_ros.settings import Setup

HELP = 'simulate a dataset and write it as a rosbag2 bag'
DESCRIPTION = (
    'Simulate the system (the pendulum, the LQR or a MuJoCo model: system.model, e.g. a'
    ' shipped arm reacher_arm, arm3_gravity or pusher_arm) under a behaviour and write the'
    ' transitions as a bag in the topic layout the sim node publishes (joint_states,'
    " commands, reward, episode). noisy-energy is the system's expert with noise: the"
    " pendulum's swing-up, a MuJoCo model's LQR (to system.reward_target with the task's"
    ' weights for the quadratic task). `poem generate gym ENV` writes a gymnasium MuJoCo task'
    ' (HalfCheetah-v5, Hopper-v5, Walker2d-v5, InvertedDoublePendulum-v5) the way D4RL made its'
    " sets: --transitions steps of --policy (random: uniform actions; or a run directory's"
    " actor), episodes of system.episode_steps (1000) from the task's reset or until it"
    ' terminates.'
)


def add_arguments(p: argparse.ArgumentParser) -> None:
    """Add the system, --out, --suite and the data's shape and behaviour."""
    p.add_argument('system', choices=[*SYSTEMS, 'gym'])
    p.add_argument(
        'env', nargs='?', choices=list(GYM_CONFIGS),
        help='with gym: the gymnasium task (its config: config/<task>.yaml, or --config)',
    )
    p.add_argument(
        '--policy', default='random',
        help="with gym: random (uniform actions in the limits, D4RL's random) or a run directory"
             " whose actor logs the episodes (D4RL's medium sets: a policy part-way trained)",
    )
    p.add_argument(
        '--transitions', type=TRANSITIONS,
        help='with gym: logged steps in all (D4RL: 1000000); the last episode is cut there',
    )
    p.add_argument(
        '--noise', type=NOISE, default=0.0,
        help='with gym and a run: N(0, noise²) added to its actions (then clipped)',
    )
    p.add_argument('--config', type=Path, help='parameter file (defaults: the built-in settings)')
    p.add_argument(
        '--out',
        type=Path,
        required=True,
        help="bag directory to create (with --suite: the directory of the suite's bags)",
    )
    p.add_argument(
        '--suite',
        action='store_true',
        help=(
            'write the pendulum datasets that stand for real logs, one bag each under OUT:'
            ' grid-7500 (the thesis 50x50x3), grid-800 (NOPG 20x20x2), random-16000 (80 random'
            ' episodes of 200 steps), demos-8000 (40 noisy-energy demonstrations from near hanging'
            ' rest), mixed-16000 (40 random + 40 noisy-energy); then poem compare --suite OUT'
        ),
    )
    p.add_argument(
        '--grid',
        type=grid,
        help='uniform grid angles x velocities x actions (pendulum), e.g. 50x50x3',
    )
    p.add_argument('--episodes', type=EPISODES, help='number of episodes (default data.episodes)')
    p.add_argument('--steps', type=STEPS, help='steps per episode (default data.steps)')
    p.add_argument(
        '--behavior',
        choices=['random', 'noisy-linear', 'energy', 'noisy-energy', 'mixed', 'zero'],
        help=(
            'behaviour policy (default behavior.kind): random actions; noisy-linear u = Kx +'
            ' noise; energy the scripted swing-up; noisy-energy its demonstrations (from near'
            ' hanging rest) with behavior.noise_std noise and behavior.slip random steps (a person'
            ' with a joystick); mixed: half the episodes random, half noisy-energy (a log of'
            ' several behaviours)'
        ),
    )
    p.add_argument('--seed', type=SEED, default=0)
    p.add_argument('--storage', choices=['mcap', 'sqlite3'], default='mcap')
    p.add_argument(
        '--compression', choices=['file', 'message', 'storage'], help='zstd compression mode'
    )


def main(a: argparse.Namespace) -> int:
    """Generate the dataset (or the suite) and write it."""
    if a.system == 'gym':
        return _generate_gym(a)
    if a.env or a.transitions or a.policy != 'random' or a.noise:
        raise UsageError(
            'env, --policy, --transitions and --noise belong to poem generate gym ENV'
        )
    cfg = load_config(a.config, a.system)
    if a.suite:
        return _generate_suite(cfg, a)
    check_generated(cfg, a.grid, a.episodes, a.steps)
    data = generate(
        cfg, grid=a.grid, episodes=a.episodes, steps=a.steps, behavior=a.behavior, seed=a.seed
    )
    stats = write_bag(
        a.out,
        data,
        cfg,
        storage=a.storage,
        compression=a.compression,
        custom_data={
            'poem_ros.generator': json.dumps({
                'grid': a.grid,
                'episodes': a.episodes,
                'steps': a.steps,
                'behavior': a.behavior,
                'seed': a.seed,
            })
        },
    )
    print(f'wrote {stats.transitions} transitions in {stats.episodes} episodes to {stats.path}')
    return 0


def _generate_suite(cfg: Setup, a: argparse.Namespace) -> int:
    """Run poem generate --suite: every dataset of the suite as its own bag under OUT."""
    if a.grid or a.episodes or a.steps or a.behavior:
        raise UsageError(
            '--suite makes its own datasets; leave out --grid, --episodes, --steps and --behavior'
        )
    if a.out.exists():
        raise UsageError(f'{a.out} exists already; give --suite a new directory')
    for name, data in suite(cfg, a.seed).items():
        stats = write_bag(
            a.out / name,
            data,
            cfg,
            storage=a.storage,
            compression=a.compression,
            custom_data={'poem_ros.generator': json.dumps({**SUITE[name], 'seed': a.seed})},
        )
        print(
            f'wrote {stats.transitions} transitions in {stats.episodes} episodes to {stats.path}'
        )
    return 0


GYM_CONFIGS = {
    'HalfCheetah-v5': 'half_cheetah.yaml',
    'Hopper-v5': 'hopper.yaml',
    'Walker2d-v5': 'walker2d.yaml',
    'InvertedDoublePendulum-v5': 'inverted_double_pendulum.yaml',
}
"""gymnasium's id → the packaged config of its task."""


def _gym_policy(a: argparse.Namespace, cfg: Setup, system: MujocoSystem,
                rng: np.random.Generator) -> Policy:
    """Return --policy: uniform random actions, or a run's actor (plus --noise), checked first."""
    if a.policy == 'random':
        if a.noise:
            raise UsageError("--noise adds to a run's actions; the random policy has none")
        return random_policy(system, rng, 1.0)
    # torch: loaded for a run's actor only, so that no other verb pays its 224 MB resident
    from poem_ros.report.evaluation import check_same_system, load_actor, numpy_policy
    run = Path(a.policy)
    check_same_system(run, cfg)
    actor = numpy_policy(load_actor(run))

    def policy(states: np.ndarray) -> np.ndarray:
        """Return the actor's action, with N(0, noise²) where asked."""
        u = actor(states)
        return u + rng.normal(0.0, a.noise, size=u.shape) if a.noise else u
    return policy


def _generate_gym(a: argparse.Namespace) -> int:
    """Run poem generate gym ENV: a D4RL-style log of a gymnasium task, written as a bag."""
    if a.env is None or a.transitions is None:
        raise UsageError('poem generate gym needs ENV and --transitions N, e.g. poem generate gym'
                         ' HalfCheetah-v5 --transitions 1000000 --out bags/halfcheetah-random')
    if a.suite or a.grid or a.episodes or a.steps or a.behavior:
        raise UsageError('poem generate gym takes --policy and --transitions, not --suite, --grid,'
                         ' --episodes, --steps or --behavior')
    cfg = load_setup(a.config or packaged_config(GYM_CONFIGS[a.env]))
    system = make_system(cfg)
    if not isinstance(system, MujocoSystem) or GYM_TASKS.get(a.env, 'inverted-double-pendulum'
                                                             ) != cfg.system.task:
        raise ConfigError(f'{a.config} does not configure {a.env} (system.task'
                          f' {cfg.system.task!r})')
    rng = np.random.default_rng(a.seed)
    policy = _gym_policy(a, cfg, system, rng)
    bar = Progress(a.transitions, f'{a.env} {a.policy}', 'step')
    data = gym_log(system, policy, a.transitions, cfg.system.episode_steps, rng, bar.update)
    bar.close()
    stats = write_bag(
        a.out, data, cfg, storage=a.storage, compression=a.compression,
        custom_data={'poem_ros.generator': json.dumps({
            'env': a.env, 'policy': a.policy, 'noise': a.noise, 'transitions': a.transitions,
            'seed': a.seed})},
    )
    ret = data.rewards.sum() / max(data.num_episodes, 1)
    print(f'wrote {stats.transitions} transitions in {stats.episodes} episodes to {stats.path}'
          f' (mean return an episode {ret:.1f}, {int(data.terminated.sum())} terminated)')
    return 0
