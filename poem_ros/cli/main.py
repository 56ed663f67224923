"""
The `poem` command: generate bags, fit POEM, evaluate, check values and gradients, benchmark.

Every failure the user can cause (a bad bag, config, run or argument: a
:class:`~poem_ros.errors.PoemError`) is one line on stderr and exit 2; anything else is a bug and
keeps its traceback.
"""

from __future__ import annotations

import argparse
from collections.abc import Callable
import json
import logging
import math
from pathlib import Path
import sys
from typing import Any, NoReturn, TYPE_CHECKING
import warnings

from poem_ros.errors import ConfigError, PoemError, RunError, UsageError
from poem_ros.scale.sweep import MAX_SEEDS, plain_name
from poem_ros.settings import (annotated_yaml, ESTIMATORS, key_bounds, key_descriptions, METHODS,
                               out_of_range, SEED_MAX, SYSTEMS)

if TYPE_CHECKING:
    from poem_ros.settings import Setup

__all__ = ['main', 'build_parser']

EXAMPLES = """examples:
  poem generate pendulum --config config/pendulum.yaml --out data/grid --grid 50x50x3
  poem fit data/grid --config config/pendulum.yaml --out runs/grid-s0 --seed 0
  poem evaluate runs/grid-s0 --config config/pendulum.yaml --json
  poem generate lqr --config config/lqr.yaml --out data/lqr --episodes 2000 --steps 20 \\
      --behavior noisy-linear
  poem gradcheck --config config/lqr.yaml --data data/lqr --policies 40 --seed 0 --json
  poem bag info data/grid --json
  # sim, recorder, learner, policy server as node processes
  poem demo --out runs/demo --json
  # recorder loss and throughput, policy-server latency
  poem bench ros --rate 1000 --duration 60
  # + states streamed at 250 Hz: commands/s, latency p99
  poem bench ros --stream-hz 250 --serve-rate-hz 50
  # the kernel baseline
  poem fit data/nopg800 --config config/pendulum_nopg.yaml --method nopg --out runs/nopg
  # table + plot on the same bags
  poem compare --data data/grid --methods poem,semi --seeds 4 --out runs/compare
  # a grid as Ray Tune trials (--address: a cluster; --resume)
  poem sweep sweep.yaml --out runs/sweep
  # s/iteration and memory vs n, POEM and NOPG
  poem bench scaling --sizes 1000,4000,16000 --out runs/scaling
  # thesis chapter 5 as PNGs + summary.md (drop --quick: full sizes)
  poem reproduce --quick --out runs/report
  # every key, resolved, with its description and range
  poem config show config/pendulum.yaml
"""


def _integers(text: str, sep: str) -> list[int] | None:
    """'50x50x3' (sep 'x') or '1000,4000' (sep ',') as integers; None if any part is not one."""
    parts = [p.strip() for p in text.lower().split(sep) if p.strip()]
    if not parts or not all(p.isascii() and p.isdigit() for p in parts):
        return None
    try:
        return [int(p) for p in parts]
    except ValueError:  # more digits than Python converts (4300)
        return None


def _grid(text: str) -> tuple[int, ...]:
    """'50x50x3' → (50, 50, 3), each size within data.grid's range."""
    values = _integers(text, 'x')
    if values is None:
        raise argparse.ArgumentTypeError(f'grid must look like 50x50x3, got {text!r}')
    shape = tuple(values)
    if len(shape) != 3 or min(shape) < 1:
        raise argparse.ArgumentTypeError(
            f'grid needs three positive sizes (angles x velocities x actions), got {text!r}'
        )
    problem = next(filter(None, (out_of_range(n, key_bounds('data.grid')) for n in shape)), None)
    if problem:
        raise argparse.ArgumentTypeError(f'each size of the grid {problem}')
    return shape


def _number(kind: type, key: str | None = None, **bounds: float) -> Callable[[str], Any]:
    """
    Return an argparse type: the text as ``kind`` (int or float), finite and within bounds.

    The bounds are those of the settings key ``key`` (so an option and the key it stands for agree)
    and any given here (minimum, above, maximum, below, as :func:`~poem_ros.settings.setting`
    takes them).
    """
    limits = {**(key_bounds(key) if key else {}), **bounds}
    word = 'an integer' if kind is int else 'a number'

    def parse(text: str) -> Any:
        try:
            value = kind(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f'must be {word}, got {text[:40]!r}') from None
        problem = out_of_range(value, limits)
        if problem:
            raise argparse.ArgumentTypeError(problem)
        return value

    return parse


_MAX_SECONDS = 7 * 86400.0
"""The longest duration or timeout an option takes: a week."""

_MAX_HZ = 1.0e6
"""The highest rate an option takes (messages per second)."""

_SEED = _number(int, minimum=0, maximum=SEED_MAX)
_SEEDS = _number(int, minimum=1, maximum=MAX_SEEDS)
_THREADS = _number(int, minimum=1, maximum=1024)
_SECONDS = _number(float, above=0.0, maximum=_MAX_SECONDS)
_EPISODES = _number(int, 'data.episodes')
_STEPS = _number(int, 'data.steps')
_ITERATIONS = _number(int, 'optimizer.iterations')

TRANSITION_BYTES = 32
"""
Memory per number of one generated transition, while it is simulated and written to its bag.

A pendulum transition (2 + 1 + 1 + 2 numbers and its flags) measured about 225 bytes on a grid
and 100 in episodes: 32 bytes a number over 2·ds + da + 4 numbers bounds both.
"""


def _available_memory() -> int:
    """Return the bytes of memory the kernel says are available now (its total where unknown)."""
    try:
        for line in Path('/proc/meminfo').read_text().splitlines():
            if line.startswith('MemAvailable:'):
                return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    import os
    return os.sysconf('SC_PAGE_SIZE') * os.sysconf('SC_PHYS_PAGES')


def _check_memory(what: str, transitions: int, state_dim: int, action_dim: int) -> None:
    """
    Refuse to generate data that cannot fit in memory, before anything is allocated.

    'the grid needs 2.3e+03 GB for 1e+10 transitions (more than the 12.1 GB available)'.
    """
    need = transitions * TRANSITION_BYTES * (2 * state_dim + action_dim + 4)
    have = _available_memory()
    if need > have:
        raise UsageError(
            f'{what} needs {need / 1e9:.3g} GB for {transitions:.3g} transitions (more than the'
            f' {have / 1e9:.3g} GB of memory available)'
        )


def _sweep_doc() -> str:
    """Return the spec format, from the module that reads it."""
    from poem_ros.scale import sweep

    return (
        'spec:'
        + (sweep.__doc__ or '').split('A spec (paths relative to the spec file)::', 1)[-1].rstrip()
        + '\n'
    )


class _Parser(argparse.ArgumentParser):
    """An ArgumentParser (also of every subcommand) whose usage errors are one line on stderr."""

    def error(self, message: str) -> NoReturn:
        """Print `<prog>: error: <message> (see <prog> --help)` and exit 2."""
        self.exit(2, f"{self.prog}: error: {' '.join(message.split())} (see {self.prog} --help)\n")


def _engine_options(p: argparse.ArgumentParser, threads_help: str) -> None:
    """
    Add the options of the commands that run many fits.

    --engine, --address, --cpus-per-trial, --threads and --quiet.
    """
    p.add_argument(
        '--engine',
        choices=('auto', 'local', 'ray'),
        default='auto',
        help=(
            'where the fits run: ray (Ray Tune trials on every core here, or on the cluster of'
            ' --address / RAY_ADDRESS), local (one after another in this process tree; needs no'
            ' Ray), auto (ray when it is installed; default)'
        ),
    )
    p.add_argument(
        '--address',
        help=(
            'a running Ray cluster, e.g. 127.0.0.1:6379 from `ray start --head` (default '
            'RAY_ADDRESS; none: Ray starts on this machine and stops at the end)'
        ),
    )
    p.add_argument(
        '--cpus-per-trial',
        type=_THREADS,
        default=1,
        help='ray: CPUs (and torch threads) of each fit (default 1)',
    )
    p.add_argument('--threads', type=_THREADS, default=2, help=threads_help)
    p.add_argument(
        '--quiet',
        action='store_true',
        help=(
            'no progress bar and no per-trial lines (a bar on a terminal, '
            'a line every 10 s in a log)'
        ),
    )


def build_parser() -> argparse.ArgumentParser:
    """Return the argument parser with every subcommand."""
    p = _Parser(
        prog='poem',
        description=(
            'Learn robot control policies from rosbag2 bags with POEM '
            '(off-policy policy gradients on a Gaussian mixture model of the logged transitions).'
        ),
        epilog=EXAMPLES,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    sub = p.add_subparsers(dest='command', required=True, metavar='COMMAND', parser_class=_Parser)

    g = sub.add_parser(
        'generate',
        help='simulate a dataset and write it as a rosbag2 bag',
        description=(
            'Simulate the system (the pendulum, the LQR or a MuJoCo model: system.model, e.g. a'
            ' shipped arm reacher_arm, arm3_gravity or pusher_arm) under a behaviour and write the'
            ' transitions as a bag in the topic layout the sim node publishes (joint_states,'
            " commands, reward, episode). noisy-energy is the system's expert with noise: the"
            " pendulum's swing-up, a MuJoCo model's LQR (to system.reward_target with the task's"
            ' weights for the quadratic task).'
        ),
    )
    g.add_argument('system', choices=list(SYSTEMS))
    g.add_argument('--config', type=Path, help='parameter file (defaults: the built-in settings)')
    g.add_argument(
        '--out',
        type=Path,
        required=True,
        help="bag directory to create (with --suite: the directory of the suite's bags)",
    )
    g.add_argument(
        '--suite',
        action='store_true',
        help=(
            'write the pendulum datasets that stand for real logs, one bag each under OUT:'
            ' grid-7500 (the thesis 50x50x3), grid-800 (NOPG 20x20x2), random-16000 (80 random'
            ' episodes of 200 steps), demos-8000 (40 noisy-energy demonstrations from near hanging'
            ' rest), mixed-16000 (40 random + 40 noisy-energy); then poem compare --suite OUT'
        ),
    )
    g.add_argument(
        '--grid',
        type=_grid,
        help='uniform grid angles x velocities x actions (pendulum), e.g. 50x50x3',
    )
    g.add_argument('--episodes', type=_EPISODES, help='number of episodes (default data.episodes)')
    g.add_argument('--steps', type=_STEPS, help='steps per episode (default data.steps)')
    g.add_argument(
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
    g.add_argument('--seed', type=_SEED, default=0)
    g.add_argument('--storage', choices=['mcap', 'sqlite3'], default='mcap')
    g.add_argument(
        '--compression', choices=['file', 'message', 'storage'], help='zstd compression mode'
    )

    f = sub.add_parser(
        'fit',
        help='fit POEM to bags and write a run directory with a deployable actor',
        description=(
            'Read the bags, fit the mixture, optimise the policy on the model only and write'
            ' RUN/{config.yaml, mixture.npz, actor.pt2, actor.state.pt, metrics.jsonl,'
            ' summary.json} (NOPG: kernels.npz for mixture.npz; averager: averager.npz; a d3rlpy'
            ' baseline: d3rlpy.d3, and an actor.state.pt that d3rlpy rebuilds its greedy policy'
            ' from). An interrupted POEM or NOPG fit resumes from RUN.partial.'
        ),
    )
    f.add_argument(
        'bags', nargs='+', type=Path, help='rosbag2 bag directories (or .mcap/.db3 files)'
    )
    f.add_argument('--config', type=Path)
    f.add_argument('--out', type=Path, required=True, help='run directory to create')
    f.add_argument(
        '--method',
        choices=list(METHODS),
        help=(
            "poem: the mixture and its exact gradient (default: the config's method); averager:"
            ' averager POEM (local linear dynamics, a value basis on logged-state centres with an'
            ' unknown state, value iteration, then the exact gradient; every choice from the data,'
            " printed); nopg: NOPG's n x n kernel model; semi: the mixture critic with the"
            ' semi-gradient; rollout: policy search through rollouts of the local linear dynamics'
            ' inside the data, from an LQR on the learned model (robots with many joints; config/'
            "robot.yaml); td3bc, iql, cql, bc: d3rlpy's algorithms with their defaults for"
            ' baselines.steps gradient steps (needs pip install "poem_ros[baselines]")'
        ),
    )
    f.add_argument(
        '--seed', type=_SEED, default=0, help='drives mixture init, policy init and resampling'
    )
    f.add_argument(
        '--components',
        help=(
            'override mixture.components: N; a comma list to choose from by BIC; auto '
            '(BIC over 25,50,100,200); dp (a Dirichlet-process mixture truncated at '
            '200 decides k)'
        ),
    )
    f.add_argument(
        '--iterations',
        type=_ITERATIONS,
        help='override optimizer.iterations (for a d3rlpy baseline: baselines.steps, its gradient'
        ' steps)',
    )
    f.add_argument(
        '--threads', type=_THREADS, default=2, help='torch threads of the fit (default 2)'
    )
    f.add_argument(
        '--restart',
        action='store_true',
        help=(
            'discard the checkpoint an unfinished fit of another config, data or seed left in'
            ' OUT.partial (without it such a fit is refused: resuming it would mix the two)'
        ),
    )
    f.add_argument(
        '--quiet',
        action='store_true',
        help=(
            'no progress bar and no choice lines (a bar on a terminal, a '
            'progress line every 10 s otherwise)'
        ),
    )

    e = sub.add_parser(
        'evaluate',
        help="judge a run's actor.pt2 on the true system",
        description=(
            'pendulum: {"hanging_down_500", "gym_mean_200"}; lqr: {"J_true", "J_hat", ...};'
            ' mujoco: {"gym_mean_N": the mean return of evaluate.gym_episodes episodes of'
            ' evaluate.gym_steps steps, "returns", "mean_length"}; robot: no ground truth'
            ' (exit 2).'
        ),
    )
    e.add_argument('run', type=Path)
    e.add_argument('--config', type=Path, help='default: RUN/config.yaml')
    e.add_argument('--json', action='store_true')
    e.add_argument(
        '--plot',
        action='store_true',
        help='also write RUN/evaluation.png (Ĵ curve, rollout from hanging down)',
    )

    v = sub.add_parser(
        'value',
        help="POEM's value of the behaviour gain against the truth on a state grid",
        description=(
            "POEM's value of the behaviour gain (or of a run's actor, --actor) against the "
            'truth on a state grid; V̂ is the mean over the guard.ensemble mixtures that poem '
            'fit would learn from. With --actor it shows how far the model behind Ĵ is from '
            'the true value of what poem fit learned.'
        ),
    )
    v.add_argument('--config', type=Path)
    v.add_argument('--data', type=Path, nargs='+', required=True)
    v.add_argument(
        '--actor',
        type=Path,
        metavar='RUN',
        help=(
            "a finished run directory: value its actor.pt2 instead of the config's behaviour gain"
        ),
    )
    v.add_argument('--seed', type=_SEED, default=0)
    v.add_argument('--json', action='store_true')

    c = sub.add_parser(
        'gradcheck',
        help="angles between POEM's gradient and the true one over many policies",
        description=(
            "Angles between POEM's gradient and the true one over many policies. The "
            'gradient is that of the objective poem fit ascends: the guard.ensemble mixtures '
            'combined by guard.pessimism.'
        ),
    )
    c.add_argument('--config', type=Path)
    c.add_argument('--data', type=Path, nargs='+', required=True)
    c.add_argument(
        '--policies', type=_number(int, 'gradcheck.policies'), help='default gradcheck.policies'
    )
    c.add_argument('--seed', type=_SEED, default=0)
    c.add_argument('--json', action='store_true')

    b = sub.add_parser(
        'bench', help='time and accuracy of each transition integral; mixture fit speed'
    )
    b.add_argument(
        'target',
        nargs='?',
        choices=['integrals', 'ros', 'scaling', 'em', 'arms', 'gate', 'fuzz'],
        default='integrals',
        help=(
            'integrals (default): the transition integrals and the mixture fit; ros: recorder loss'
            ' and throughput at --rate Hz, policy-server latency (node processes over DDS);'
            ' scaling: seconds per gradient step against n; em: EM on millions of transitions,'
            ' whole vs sharded vs Ray; arms: the arm suite (2-, 3- and 7-joint MuJoCo arms from'
            " random, demonstrated and mixed logs, config/robot.yaml's learning sections) against"
            ' zero action, the expert and the LQR on the true physics; gate: the policy'
            " server's load-gate figures of each run under --runs (at a limit on the grid and on"
            ' the logged states, back-and-forth chatter) beside those of a hostile comb; fuzz:'
            ' --cases seeded mutations of configs, sweep specs, metadata.yaml and mcap/sqlite3'
            ' bags (and FIFOs) fed to config show, the sweep spec reader, bag info, bag recover'
            ' and fit: each must end in status 0 or one error line, never a traceback or a hang'
        ),
    )
    b.add_argument('--cases', type=_number(int, minimum=1, maximum=1_000_000), default=500,
                   help='fuzz: mutated inputs (default 500; each bag one also runs bag recover)')
    b.add_argument(
        '--runs', default='runs',
        help='gate: runs, or directories searched for runs (comma list, default runs)',
    )
    b.add_argument('--arms', default='reacher,arm3,arm7', help='arms: which arms (comma list)')
    b.add_argument(
        '--logs', default='random,noisy-energy,mixed', help='arms: which logs of each (comma list)'
    )
    b.add_argument('--seeds', default='0', help='arms: seeds (comma list, default 0)')
    b.add_argument(
        '--baseline-steps',
        type=_number(int, 'baselines.steps'),
        default=15000,
        help='arms: gradient steps of the d3rlpy methods among --methods (default 15000)',
    )
    b.add_argument('--config', type=Path)
    b.add_argument('--seed', type=_SEED, default=0)
    b.add_argument(
        '--rate',
        type=_number(float, above=0.0, maximum=_MAX_HZ),
        default=1000.0,
        help='ros: state+command+reward messages per second',
    )
    b.add_argument('--duration', type=_SECONDS, default=60.0, help='ros: seconds of publishing')
    b.add_argument(
        '--stream-hz',
        type=_number(float, minimum=0.0, maximum=_MAX_HZ),
        default=0.0,
        help=(
            'ros: also stream states at this rate to a policy server for --stream-seconds and'
            ' count the commands per second and its latency percentiles (default 0: not run)'
        ),
    )
    b.add_argument(
        '--serve-rate-hz',
        type=_number(float, 'policy_server.rate_hz'),
        default=0.0,
        help='ros: policy_server.rate_hz of the streamed server (0: one command per state)',
    )
    b.add_argument(
        '--stream-seconds',
        type=_number(float, above=1.0, maximum=_MAX_SECONDS),
        default=10.0,
        help='ros: seconds of streaming (default 10)',
    )
    b.add_argument(
        '--latency-states',
        type=_number(int, minimum=1, maximum=10**6),
        default=2000,
        help='ros: states sent to the policy server',
    )
    b.add_argument(
        '--actor',
        type=Path,
        help='ros: the run (with its actor.state.pt) served; default a fresh actor of the config',
    )
    b.add_argument(
        '--out',
        type=Path,
        help=(
            'ros: where bags and logs go (default a temporary directory); '
            'scaling: where scaling.json/.png go (default .); em: em.json and '
            'the mixtures (default em-bench); fuzz: where the cases are written and kept'
            ' (default a temporary directory)'
        ),
    )
    b.add_argument(
        '--sizes',
        help=(
            'scaling, em: numbers of transitions n (comma list; default scaling '
            '1000,4000,16000,64000,256000, em 1000000,4000000)'
        ),
    )
    b.add_argument(
        '--em-modes',
        default='whole,sharded,ray',
        help=(
            'em: whole (in memory), sharded (a memory map, '
            'shard by shard), ray (shards on Ray workers)'
        ),
    )
    b.add_argument(
        '--shard-rows',
        type=_number(int, minimum=1, maximum=10**9),
        default=250000,
        help='em: rows per shard (default 250000)',
    )
    b.add_argument(
        '--em-iterations',
        type=_number(int, 'mixture.max_iter'),
        default=10,
        help='em: EM steps timed (no early stop; default 10)',
    )
    b.add_argument(
        '--workers',
        type=_number(int, minimum=1, maximum=4096),
        default=2,
        help='em: Ray workers (CPUs) of the ray mode (default 2)',
    )
    b.add_argument(
        '--methods',
        help=(
            f"scaling: methods measured, from {', '.join(ESTIMATORS)} (default averager,poem,nopg;"
            ' the averager at k_g 40, without its value-iteration start: the step is what is'
            f" timed); arms: methods fitted, from {', '.join(METHODS)} (default rollout)"
        ),
    )
    b.add_argument(
        '--steps',
        type=_number(int, minimum=1, maximum=10**4),
        default=3,
        help='scaling: gradient steps timed per size (the fastest counts)',
    )
    b.add_argument(
        '--cap',
        type=_SECONDS,
        default=120.0,
        help='scaling: stop growing n for a method once one step takes longer (seconds)',
    )
    b.add_argument(
        '--threads', type=_THREADS, default=2, help='scaling: torch threads of each measurement'
    )
    b.add_argument(
        '--nopg-sparse-k',
        type=_number(int, 'nopg.sparse_k'),
        default=50,
        help='scaling: NOPG keeps the k largest entries of each row of P (0: dense P and LU)',
    )
    b.add_argument(
        '--policies',
        type=_number(int, minimum=1, maximum=10**4),
        default=3,
        help=(
            'integrals: fresh seeded policies the angle and P error are averaged over (--quick: 1)'
        ),
    )
    b.add_argument('--reference-samples', type=_number(int, 'transition.samples'), default=20000,
                   help='common random draws per component of the reference integral')
    b.add_argument(
        '--mixture-components',
        type=_number(int, 'mixture.components'),
        default=50,
        help='k of the timed mixture fit',
    )
    b.add_argument(
        '--quick', action='store_true', help='small data and reference (seconds, for smoke tests)'
    )
    b.add_argument('--json', action='store_true')

    d = sub.add_parser(
        'demo',
        help=(
            'closed loop over topics: sim + behaviour -> recorder -> learner -> '
            'policy server, judged from the recorded run'
        ),
        description=(
            'Run the nodes as separate processes: collect episodes '
            'with the sim and the recorder, fit them with the learner node, deploy the announced '
            'actor with the policy server from hanging down, and print the closed-loop return '
            'computed from the recorded joint_states next to the offline evaluation of the same '
            'actor.pt2.'
        ),
    )
    d.add_argument(
        '--config', type=Path, help='parameter file (default: the shipped config/pendulum.yaml)'
    )
    d.add_argument(
        '--out',
        type=Path,
        help='demo directory (default runs/demo-<time>); bags, runs, logs go here',
    )
    d.add_argument(
        '--data',
        choices=['grid', 'random', 'behavior'],
        default='grid',
        help=(
            'what the collection logs: grid = the data.grid lattice of start states, one step each'
            ' with the sweep behaviour (the thesis grid, over topics); random = random actions'
            " from uniform starts; behavior = the config's behavior.kind from there (e.g."
            ' noisy-energy demonstrations) (default grid)'
        ),
    )
    d.add_argument(
        '--episodes',
        type=_EPISODES,
        default=750,
        help='random data: episodes collected (default 750)',
    )
    d.add_argument(
        '--steps', type=_STEPS, default=10, help='random data: steps per episode (default 10)'
    )
    d.add_argument('--iterations', type=_ITERATIONS, help='override optimizer.iterations')
    d.add_argument(
        '--rounds',
        type=_number(int, minimum=0, maximum=1000),
        default=0,
        help=(
            'iterated learning after the deploy: each round the current actor explores over topics'
            ' (--explore-episodes episodes of --steps steps from initial_state, N(0,'
            ' --explore-std²) on its actions, recorded), the learner refits every bag so far, and'
            ' the new actor is deployed and judged from hanging down; demo.json lists the return'
            ' per round (default 0)'
        ),
    )
    d.add_argument(
        '--explore-episodes',
        type=_number(int, minimum=1, maximum=10**6),
        default=20,
        help='rounds: episodes explored per round (default 20)',
    )
    d.add_argument(
        '--explore-std',
        type=_number(float, 'policy_server.explore_std'),
        default=0.5,
        help="rounds: std of the exploration noise on the actor's actions (default 0.5)",
    )
    d.add_argument(
        '--seed', type=_SEED, default=0, help='seeds the sim, the behaviour and the fit'
    )
    d.add_argument(
        '--realtime',
        action='store_true',
        help='step the sim on its 1/dt timer instead of lock step',
    )
    d.add_argument(
        '--timeout', type=_SECONDS, default=1800.0, help='seconds allowed per phase (default 1800)'
    )
    d.add_argument('--json', action='store_true')

    cmp_ = sub.add_parser(
        'compare',
        help='methods x datasets x seeds on the same bags, judged on the true system',
        description=(
            'Fit every method to every dataset for every seed (each a `poem fit` + '
            '`poem evaluate` in a child process) and print, write and plot the table: '
            'return (pendulum hanging_down_500, mean over seeds), gradient steps, wall '
            'time, peak memory. Runs stay under OUT/runs for inspection.'
        ),
    )
    cmp_.add_argument(
        '--config', type=Path, help='parameter file for every method without its own'
    )
    cmp_.add_argument(
        '--config-for',
        action='append',
        default=[],
        metavar='METHOD=FILE',
        help="a method's own parameter file, e.g. nopg=config/pendulum_nopg.yaml (repeatable)",
    )
    cmp_.add_argument('--data', type=Path, nargs='+', help='one bag per dataset')
    cmp_.add_argument(
        '--suite',
        type=Path,
        metavar='DIR',
        help='every bag in DIR as a dataset (what poem generate --suite wrote), besides --data',
    )
    cmp_.add_argument(
        '--merge',
        type=Path,
        nargs='+',
        metavar='DIR',
        help=(
            'instead of fitting: merge the compare.json of earlier compares (e.g. methods run side'
            ' by side) into one table and plot in --out'
        ),
    )
    cmp_.add_argument(
        '--methods', default='averager,poem,nopg,semi', help=f"comma list of {', '.join(METHODS)}"
    )
    cmp_.add_argument('--seeds', type=_SEEDS, default=3, help='seeds 0 … N-1 per cell (default 3)')
    cmp_.add_argument(
        '--iterations',
        type=_ITERATIONS,
        help=(
            'override optimizer.iterations of poem, nopg and semi (the d3rlpy '
            'baselines run baselines.steps)'
        ),
    )
    _engine_options(
        cmp_,
        'local: torch threads of each fit (default 2; use 1 while other jobs share the cores)',
    )
    cmp_.add_argument(
        '--reference',
        action='append',
        default=[],
        metavar='LABEL=SCORE',
        help=(
            "a known score drawn as a dashed line and listed under the table, e.g. 'DP"
            " oracle=-301' (repeatable; given, not measured)"
        ),
    )
    cmp_.add_argument(
        '--out', type=Path, required=True, help='directory for runs, compare.json/.md/.png'
    )
    cmp_.add_argument('--json', action='store_true')

    rep = sub.add_parser(
        'reproduce',
        help="regenerate the thesis's chapter 5 as PNG figures + JSON + Markdown",
        description=(
            'Data distributions, value prediction against the truth (LQR closed form, '
            'pendulum rollouts), gradient angles against the truth, learning curves '
            'of the true return over seeds with Ĵ alongside — from the shipped configs.'
        ),
    )
    rep.add_argument(
        '--out',
        type=Path,
        required=True,
        help='report directory (summary.md, summary.json, *.png)',
    )
    rep.add_argument(
        '--quick', action='store_true', help='small sizes: a few minutes (what the tests run)'
    )
    rep.add_argument(
        '--seeds', type=_SEEDS, help='seeds of the learning curves (default 6; quick 2)'
    )
    _engine_options(rep, 'local: torch threads of the report (default 2)')
    rep.add_argument('--json', action='store_true')

    sw = sub.add_parser(
        'sweep',
        help=(
            'a grid of fits from a YAML spec (datasets x methods x config variants x seeds) '
            "as Ray Tune trials; compare's table, plot and JSON"
        ),
        description=(
            'Run every trial of SPEC (one `poem fit` + `poem evaluate` in its own process '
            'with one torch thread each) as a Ray Tune trial: on every core here by '
            'default, on a cluster with --address. A failed trial is reported with its '
            'error and the sweep goes on; --resume continues an interrupted sweep without '
            'redoing a finished trial (an unfinished fit resumes from its checkpoint, a '
            "failed one runs again). Results: OUT/compare.json, .md, .png; every trial's "
            'run under OUT/runs with its TensorBoard event files (tensorboard --logdir '
            'OUT/runs shows them side by side).'
        ),
        epilog=_sweep_doc(),
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    sw.add_argument('spec', type=Path, help='the sweep spec (YAML; see below)')
    sw.add_argument('--out', type=Path, required=True, help='directory for runs and results')
    sw.add_argument('--resume', action='store_true', help='continue the sweep in OUT (same spec)')
    sw.add_argument('--reference', action='append', default=[], metavar='LABEL=SCORE',
                    help='a known score drawn as a dashed line (repeatable; given, not measured)')
    _engine_options(sw, 'local engine: torch threads of each fit (default 2)')
    sw.add_argument('--json', action='store_true')

    bag = sub.add_parser('bag', help='inspect or convert bags')
    bsub = bag.add_subparsers(
        dest='bag_command', required=True, metavar='ACTION', parser_class=_Parser
    )
    bi = bsub.add_parser(
        'info', help='topics, counts, duration, episodes, extractable transitions, problems'
    )
    bi.add_argument('bag', type=Path)
    bi.add_argument('--config', type=Path)
    bi.add_argument('--json', action='store_true')
    bx = bsub.add_parser(
        'export',
        help=(
            'write the extracted transitions for other tools: an .npz of arrays, '
            "d3rlpy's MDPDataset (.h5) or a Minari dataset (raw states)"
        ),
        description=(
            'The transitions BAG holds (as poem fit reads them) written to OUT: --format npz '
            '(default) holds states, actions, rewards, next_states, terminated, truncated, '
            "episodes; --format d3rlpy is d3rlpy's MDPDataset (ReplayBuffer.load reads it; "
            'the optional extra poem_ros[baselines]); --format minari makes OUT a Minari '
            'datasets directory holding the dataset --dataset-id (default '
            'poem_ros/<bag name>-v0; MINARI_DATASETS_PATH=OUT minari.load_dataset(id) reads '
            "it; pip install 'minari[hdf5]')."
        ),
    )
    bx.add_argument('bag', type=Path)
    bx.add_argument('--config', type=Path)
    bx.add_argument('--out', type=Path, required=True)
    bx.add_argument('--format', choices=('npz', 'd3rlpy', 'minari'), default='npz')
    bx.add_argument('--dataset-id', help='minari: the dataset id (default poem_ros/<bag name>-v0)')
    br = bsub.add_parser(
        'recover',
        help=(
            'salvage what an unfinished mcap or sqlite3 bag holds (a killed recorder, '
            'a full disk) into a new, finished bag'
        ),
        description=(
            'Reads the MCAP records of BAG (a bag_NNNN.partial directory, one .mcap or one '
            '.db3) from the start and keeps every chunk that reached the disk whole, or reads '
            "a sqlite3 bag's committed rows (from a copy: the source's journal is never "
            'rolled back in place), and writes them as the finished bag OUT; BAG is left as '
            'it is. A recorder flushes whole chunks (commits, with sqlite3) every '
            'recorder.flush_every_s seconds, so at most that much is lost.'
        ),
    )
    br.add_argument('bag', type=Path)
    br.add_argument('--out', type=Path, required=True, help='the new bag directory')
    br.add_argument('--json', action='store_true')

    cfg = sub.add_parser(
        'config',
        help='show a config file resolved, every key with its description and range',
        description=(
            'Config files are ROS parameter files: every key lives under '
            '/**: ros__parameters:, has a default, a type and a valid range. '
            '`poem config show FILE` prints FILE resolved over the defaults.'
        ),
        epilog='keys:\n'
        + '\n'.join(
            f'  {k}: {h}' + (f' [{r}]' if r else '') for k, (h, r) in key_descriptions().items()
        ),
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    csub = cfg.add_subparsers(
        dest='config_command', required=True, metavar='ACTION', parser_class=_Parser
    )
    cs = csub.add_parser('show', help='print the resolved config as a commented parameter file')
    cs.add_argument(
        'file', type=Path, nargs='?', help='parameter file (default: the built-in settings)'
    )
    return p


def _config(path: Path | None, system: str | None = None) -> Setup:
    """Load the config; a positional system overrides the default system but never a file's."""
    from poem_ros.settings import load_setup
    cfg = load_setup(path)
    if system is not None and cfg.system.name != system:
        if path is not None:
            raise ConfigError(f"{path} configures system '{cfg.system.name}', not '{system}'")
        cfg = load_setup(None, overrides={'system': {'name': system}})
    return cfg


def _emit(obj: dict[str, Any], as_json: bool) -> None:
    """Print JSON, or a readable key: value listing."""
    if as_json:
        print(json.dumps(obj, default=float))
        return
    for key, value in obj.items():
        if isinstance(value, float):
            print(f'{key}: {value:.6g}')
        elif isinstance(value, (list, dict)) and len(json.dumps(value, default=float)) > 200:
            print(f'{key}: ({len(value)} entries; use --json)')
        else:
            print(f'{key}: {value}')


def _limit_threads() -> None:
    """
    Import torch and cap its threads at two.

    Called by commands that compute, once their input is read.
    """
    from poem_ros.learn.run import limit_threads
    limit_threads()


class _Held(logging.Handler):
    """Keeps log records instead of printing them."""

    def __init__(self) -> None:
        """Return an empty store of records."""
        super().__init__()
        self.records: list[logging.LogRecord] = []

    def emit(self, record: logging.LogRecord) -> None:
        """Keep the record."""
        self.records.append(record)


BIG_BAG = 100_000
"""Messages from which reading a bag gets a progress bar of its own."""


def _read(paths: list[Path], cfg: Setup, quiet: bool = False) -> Any:
    """
    Read transitions, printing the warnings only when it succeeds.

    Its error already repeats them; a progress bar for each big bag.
    """
    from poem_ros.bags import read_transitions
    from poem_ros.cli.progress import Progress
    bars: dict[Path, Progress] = {}

    def progress(bag: Path, done: int, total: int) -> None:
        if quiet or total < BIG_BAG:
            return
        if bag not in bars:
            bars[bag] = Progress(total, f'reading {bag.name}', 'msg')
        bars[bag].update(done)
        if done >= total:
            bars[bag].close()

    logger, held = logging.getLogger('poem_ros.bags'), _Held()
    propagate, logger.propagate = logger.propagate, False
    logger.addHandler(held)
    try:
        data = read_transitions(paths, cfg, progress)
    finally:
        logger.removeHandler(held)
        logger.propagate = propagate
    for record in held.records:
        logger.handle(record)
    return data


def _cmd_generate(a: argparse.Namespace) -> int:
    from poem_ros.bags import write_bag
    from poem_ros.envs.generators import generate
    cfg = _config(a.config, a.system)
    if a.suite:
        return _generate_suite(cfg, a)
    _check_generated(cfg, a.grid, a.episodes, a.steps)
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


def _check_generated(
    cfg: Setup, grid: tuple[int, ...] | None, episodes: int | None, steps: int | None
) -> None:
    """
    Refuse data that cannot fit in memory, before it is simulated.

    A grid, or episodes × steps (default cfg.data's), as :func:`poem_ros.envs.generators.generate`
    takes them.
    """
    from poem_ros.envs.systems import make_system
    system = make_system(cfg)
    dims = system.state_dim, system.action_dim
    if grid is not None:
        _check_memory('the grid', math.prod(grid), *dims)
        return
    n = cfg.data.episodes if episodes is None else episodes
    t = cfg.data.steps if steps is None else steps
    _check_memory(f'the data ({n} episodes of {t} steps)', n * t, *dims)


def _generate_suite(cfg: Any, a: argparse.Namespace) -> int:
    """Run poem generate --suite: every dataset of the suite as its own bag under OUT."""
    from poem_ros.bags import write_bag
    from poem_ros.envs.generators import SUITE, suite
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


def _cmd_fit(a: argparse.Namespace) -> int:
    cfg = _config(a.config)
    over: dict[str, Any] = {}
    if a.components == 'dp':
        over['mixture'] = {'components': [200], 'select_k': 'dp'}
    elif a.components:
        comps = _integers(a.components.replace('auto', '25,50,100,200'), ',')
        if comps is None:
            raise UsageError(
                f'--components takes N, a comma list, auto or dp, got {a.components!r}'
            )
        over['mixture'] = {'components': comps, 'select_k': 'bic'}
    if a.method is not None:
        over['method'] = a.method
    if over:
        cfg = cfg.override(over)
    if a.iterations is not None:
        key = ('baselines', 'steps') if cfg.offline_rl else ('optimizer', 'iterations')
        cfg = cfg.override({key[0]: {key[1]: a.iterations}})
    from poem_ros.cli.progress import Progress
    from poem_ros.learn.estimators import j_hat_label
    from poem_ros.learn.run import fit_bags, progress_figures
    baseline = cfg.offline_rl
    j_name = j_hat_label(cfg.method)
    bar = Progress(
        cfg.gradient_steps, f'poem fit ({cfg.method})', 'step' if baseline else 'it', quiet=a.quiet
    )

    def progress(row: dict[str, Any]) -> None:
        if baseline:
            bar.update(
                row['iteration'],
                ' '.join(f'{k} {v:.3g}' for k, v in progress_figures(row).items()),
            )
        else:
            bar.update(
                row['iteration'] + 1, f"{j_name} {row['j_hat']:.4g} |∇| {row['grad_norm']:.3g}"
            )

    try:
        summary = fit_bags(
            cfg,
            a.bags,
            a.out,
            a.seed,
            bar.write,
            progress,
            read=lambda paths, setup: _read(paths, setup, a.quiet),
            restart=a.restart,
            threads=a.threads,
        )
    finally:
        bar.close()
    if baseline:
        print(
            f"wrote {a.out}: {cfg.method} (d3rlpy {summary['d3rlpy']}), {summary['iterations']}"
            f" gradient steps ({summary['seconds_per_iteration']:.3g} s each),"
            f" {summary['components']} parameters"
        )
    else:
        print(
            f"wrote {a.out}: {j_name} {summary['j_hat']:.6g}, k {summary['components']}, "
            f"{summary['iterations']} iterations ({summary['seconds_per_iteration']:.3g} s each), "
            f"checkpoint of iteration {summary['selected_iteration']} ({summary['selected_by']})"
        )
    return 0


def _cmd_evaluate(a: argparse.Namespace) -> int:
    _limit_threads()
    from poem_ros.report.evaluation import evaluate_run
    path = a.config if a.config is not None else a.run / 'config.yaml'
    cfg = _config(path)
    figures = evaluate_run(a.run, cfg)
    if a.plot:
        from poem_ros.report.plots import plot_run
        figures['plot'] = str(plot_run(a.run, cfg, figures))
    _emit(figures, a.json)
    return 0


def _cmd_value(a: argparse.Namespace) -> int:
    _limit_threads()
    from poem_ros.report.evaluation import check_same_system, load_actor
    from poem_ros.report.value import value_prediction
    cfg = _config(a.config)
    if a.actor is not None:
        check_same_system(a.actor, cfg)
    actor = load_actor(a.actor) if a.actor is not None else None
    policy = f'actor of {a.actor}' if a.actor is not None else 'behaviour gain'
    _emit(value_prediction(cfg, _read(a.data, cfg), a.seed, actor, policy), a.json)
    return 0


def _cmd_gradcheck(a: argparse.Namespace) -> int:
    _limit_threads()
    from poem_ros.report.gradcheck import gradcheck
    cfg = _config(a.config)
    n = a.policies if a.policies is not None else cfg.gradcheck.policies
    _emit(gradcheck(cfg, _read(a.data, cfg), n, a.seed), a.json)
    return 0


def _bench_ros(a: argparse.Namespace) -> int:
    import tempfile

    from poem_ros.cli.bench_ros import bench_policy_server, bench_policy_stream, bench_recorder
    cfg = _config(a.config)
    with tempfile.TemporaryDirectory(prefix='poem-bench-ros-') as tmp:
        out = a.out or Path(tmp)
        out.mkdir(parents=True, exist_ok=True)
        actor = a.actor
        if actor is None:
            from poem_ros.core.policies import export_actor, save_state
            from poem_ros.envs.generators import generate
            from poem_ros.learn.objective import make_actor, state_map_of
            from poem_ros.learn.run_seal import seal_run
            data = generate(cfg, episodes=4, steps=10, seed=a.seed)
            sm = state_map_of(cfg)
            module, spec, scale = make_actor(cfg, sm, data, a.seed)
            actor = out / 'actor'
            actor.mkdir(exist_ok=True)
            save_state(module, spec, sm, scale, actor / 'actor.state.pt')
            export_actor(module, spec['state_dim'], actor / 'actor.pt2')
            seal_run(actor)
        result = {
            'recorder': bench_recorder(cfg, out / 'recorder', a.rate, a.duration),
            'policy_server': bench_policy_server(
                cfg, actor, out / 'policy_server', a.latency_states
            ),
        }
        if a.stream_hz > 0:
            result['policy_stream'] = bench_policy_stream(
                cfg, actor, out / 'policy_stream', a.stream_hz, a.serve_rate_hz, a.stream_seconds
            )
    _emit(result, a.json)
    return 0


MAX_SIZE = 10**9
"""The most transitions a benchmark size (--sizes) may name."""


def _sizes(text: str) -> list[int]:
    """--sizes as numbers, each at most :data:`MAX_SIZE`."""
    sizes = _integers(text, ',')
    if sizes is None:
        raise UsageError(f'--sizes takes a comma list of numbers, got {text!r}')
    if max(sizes) > MAX_SIZE:
        raise UsageError(f'--sizes takes numbers up to {MAX_SIZE}, got {max(sizes)}')
    return sizes


def _bench_em(a: argparse.Namespace) -> int:
    from poem_ros.report.em_scale import EM_MODES, em_scale
    sizes = _sizes(a.sizes or '1000000,4000000')
    modes = [m.strip() for m in a.em_modes.split(',') if m.strip()]
    if any(m not in EM_MODES for m in modes) or not modes:
        raise UsageError(
            f"--em-modes takes a comma list of {', '.join(EM_MODES)}, got {a.em_modes!r}"
        )
    if min(sizes) < 10 * a.mixture_components:
        raise UsageError(
            f'bench em needs sizes of at least 10 rows per component (--mixture-components'
            f' {a.mixture_components}: {10 * a.mixture_components}), got {min(sizes)}'
        )
    out = a.out or Path('em-bench')
    log = (lambda _: None) if a.json else (lambda m: print(m, flush=True))
    result = em_scale(
        sizes,
        modes,
        a.mixture_components,
        a.shard_rows,
        a.em_iterations,
        a.workers,
        a.seed,
        out,
        a.threads,
        log,
    )
    (out / 'em.json').write_text(json.dumps(result, indent=2, default=float))
    if a.json:
        print(json.dumps(result, default=float))
    else:
        print(f"wrote {out / 'em.json'}")
    return 0


def _bench_scaling(a: argparse.Namespace) -> int:
    from poem_ros.report.scaling import plot_scaling, scaling
    from poem_ros.settings import packaged_config
    config = a.config if a.config is not None else packaged_config('pendulum.yaml')
    _config(config)
    sizes = _sizes(a.sizes or '1000,4000,16000,64000,256000')
    methods = [m.strip() for m in (a.methods or 'averager,poem,nopg').split(',') if m.strip()]
    if not sizes or min(sizes) < 10 or any(m not in ESTIMATORS for m in methods):
        raise UsageError(
            f"--sizes needs numbers >= 10 and --methods names from {', '.join(ESTIMATORS)}"
        )
    overrides = {
        'poem': {'guard': {'ensemble': 1, 'pessimism': 0.0}},
        'semi': {'guard': {'ensemble': 1, 'pessimism': 0.0}},
        'nopg': {'nopg': {'sparse_k': a.nopg_sparse_k}},
        'averager': {'averager': {'components': [40], 'distil_steps': 0}},
    }  # the step, not its start
    log = (lambda _: None) if a.json else (lambda m: print(m, flush=True))
    result = scaling(
        config, methods, sizes, a.steps, a.seed, overrides, a.cap, a.threads, log
    )
    out = a.out or Path('.')
    out.mkdir(parents=True, exist_ok=True)
    (out / 'scaling.json').write_text(json.dumps(result, indent=2, default=float))
    result['plot'] = str(plot_scaling(result, out / 'scaling.png'))
    if a.json:
        print(json.dumps(result, default=float))
    else:
        print(f"wrote {out / 'scaling.json'} and {result['plot']}")
    return 0


def _bench_gate(a: argparse.Namespace) -> int:
    """Print the load-gate figures of the runs under --runs, and the comb's beside each."""
    from poem_ros.report.gate import bench_gate, find_runs, gate_table
    runs = find_runs(Path(x.strip()) for x in a.runs.split(',') if x.strip())
    if not runs:
        raise UsageError(f'no run (a directory with summary.json) under {a.runs}')
    rows = bench_gate(runs)
    if a.json:
        print(json.dumps(rows, default=float))
    else:
        print(gate_table(rows))
    return 0


def _bench_fuzz(a: argparse.Namespace) -> int:
    """Fuzz the readers of untrusted input; status 1 if any case broke the guarantee."""
    import tempfile

    from poem_ros.report.fuzz import fuzz
    _limit_threads()
    with tempfile.TemporaryDirectory(prefix='poem-fuzz-') as tmp:
        work = a.out or Path(tmp)
        result = fuzz(work, a.cases, a.seed, log=lambda line: print(line, file=sys.stderr))
    if a.json:
        print(json.dumps(result))
    else:
        print(f"{result['cases']} cases (seed {result['seed']}): "
              + ', '.join(f'{k} {v}' for k, v in sorted(result['counts'].items())))
        for f in result['failures']:
            print(f"  {f['status']}: {f['kind']}: {' '.join(f['argv'])}: {f['detail']}")
    return 1 if result['failures'] else 0


def _bench_arms(a: argparse.Namespace) -> int:
    """Run the arm suite and print its table (arms.json under --out, default arms-bench)."""
    from poem_ros.report.arms import arms_table, bench_arms, check_choices
    arms, logs, methods = ([x.strip() for x in text.split(',') if x.strip()]
                           for text in (a.arms, a.logs, a.methods or 'rollout'))
    check_choices(arms, logs, methods)
    seeds = _integers(a.seeds, ',')
    if not seeds or max(seeds) > SEED_MAX:
        raise UsageError(
            f'--seeds takes a comma list of integers from 0 to {SEED_MAX}, got {a.seeds!r}'
        )
    out = a.out or Path('arms-bench')
    if out.exists() and any(out.iterdir()):
        raise UsageError(f'{out} exists and is not empty; choose another --out')
    _limit_threads()
    result = bench_arms(out, arms, logs, seeds, methods, a.baseline_steps,
                        (lambda _: None) if a.json else (lambda m: print(m, flush=True)))
    if a.json:
        print(json.dumps(result, default=float))
    else:
        print(arms_table(result))
        print(f"wrote {out / 'arms.json'}")
    return 0


def _cmd_bench(a: argparse.Namespace) -> int:
    if a.target == 'ros':
        return _bench_ros(a)
    if a.target == 'scaling':
        return _bench_scaling(a)
    if a.target == 'em':
        return _bench_em(a)
    if a.target == 'arms':
        return _bench_arms(a)
    if a.target == 'gate':
        return _bench_gate(a)
    if a.target == 'fuzz':
        return _bench_fuzz(a)
    _limit_threads()
    from poem_ros.envs.generators import generate
    from poem_ros.envs.systems import make_system
    from poem_ros.report.bench import bench_integrals, bench_mixture
    cfg = _config(a.config)
    if cfg.method not in (
        'poem',
        'semi',
    ):  # the integrals are those of POEM's mixture, whatever the file fits with
        cfg = cfg.override({'method': 'poem'})
    grid = make_system(cfg).grid_data
    if a.quick:
        data = (generate(cfg, grid=(10, 10, 3), seed=a.seed) if grid
                else generate(cfg, episodes=40, steps=10, seed=a.seed))
        cfg = cfg.override({'mixture': {'components': [8]}, 'transition': {'samples': 200}})
        out = bench_integrals(cfg, data, a.seed, policies=1, reference_samples=2000, repeats=1)
        out['mixture'] = bench_mixture(cfg, data, 8, a.seed)
    else:
        _check_generated(cfg, tuple(cfg.data.grid) if grid else None, None, None)
        data = (
            generate(cfg, grid=tuple(cfg.data.grid), seed=a.seed)
            if grid
            else generate(cfg, seed=a.seed)
        )
        out = bench_integrals(
            cfg, data, a.seed, policies=a.policies, reference_samples=a.reference_samples
        )
        mix_data = data if grid else generate(cfg, episodes=2000, steps=20, seed=a.seed)
        out['mixture'] = bench_mixture(cfg, mix_data, a.mixture_components, a.seed)
    _emit(out, a.json)
    return 0


def _cmd_bag(a: argparse.Namespace) -> int:
    from poem_ros.bags import bag_info
    if a.bag_command == 'recover':
        from poem_ros.bags.recover import recover_bag
        _emit(recover_bag(a.bag, a.out), a.json)
        return 0
    cfg = _config_from_bag(a.bag) if a.config is None else _config(a.config)
    if a.bag_command == 'info':
        _emit(bag_info(a.bag, cfg), a.json)
        return 0
    data = _read([a.bag], cfg)
    if a.format == 'd3rlpy':
        from poem_ros.baselines.offline_rl import export_d3rlpy
        export_d3rlpy(data, a.out)
    elif a.format == 'minari':
        from poem_ros.baselines.minari_export import export_minari, minari_id
        from poem_ros.envs.systems import make_system
        system = make_system(cfg)
        dataset_id = a.dataset_id or minari_id(a.bag.resolve().name)
        where = export_minari(
            data, a.out, dataset_id, system.state_box(cfg), (system.action_low, system.action_high)
        )
        print(f'wrote {len(data)} transitions to the Minari dataset {dataset_id} in {where} '
              f'(MINARI_DATASETS_PATH={a.out} minari.load_dataset({dataset_id!r}))')
        return 0
    else:
        data.to_npz(str(a.out))
    print(f'wrote {len(data)} transitions in {data.num_episodes} episodes to {a.out} ({a.format})')
    return 0


def _config_from_bag(bag: Path) -> Setup:
    """
    Return the config a poem_ros bag carries, else the defaults.

    A stock bag of the default topics, or one whose metadata cannot be read: bag info then says
    what it can. A stored config the bounded YAML loader refuses (aliases, deep nesting) is a
    BagError line, not a fallback to the defaults.
    """
    from poem_ros.bags.reader import bag_config_text, bag_custom_data
    from poem_ros.errors import BagError
    from poem_ros.settings import load_setup, setup_from_text
    try:
        custom = bag_custom_data(bag)
    except BagError:
        custom = {}
    text = bag_config_text(custom, bag)
    return (
        setup_from_text(text, f'{bag} (custom data poem_ros.config)') if text else load_setup(None)
    )


def _cmd_config(a: argparse.Namespace) -> int:
    print(annotated_yaml(_config(a.file)), end='')
    return 0


def _cmd_compare(a: argparse.Namespace) -> int:
    from poem_ros.report.compare import merge
    _references(a.reference)  # refused before anything runs
    if a.merge:
        if a.data:
            raise UsageError(
                'give either --data (fit and judge) or --merge (combine earlier results), not both'
            )
        results = []
        for d in a.merge:
            path = d / 'compare.json' if d.is_dir() else d
            if not path.is_file():
                raise UsageError(f'no compare.json in {d}')
            results.append(_compare_result(path))
        result = merge(results)
        a.out.mkdir(parents=True, exist_ok=True)
        (a.out / 'compare.json').write_text(json.dumps(result, indent=2, default=float))
        return _report_compare(result, a)
    if a.suite is not None:
        if not a.suite.is_dir():
            raise UsageError(f'--suite {a.suite} is not a directory')
        found = sorted(p for p in a.suite.iterdir() if (p / 'metadata.yaml').is_file())
        if not found:
            raise UsageError(f'no bags (directories with metadata.yaml) in {a.suite}')
        a.data = list(a.data or []) + found
    if not a.data:
        raise UsageError('poem compare needs --data BAG... or --suite DIR (or --merge DIR...)')
    methods = [m.strip() for m in a.methods.split(',') if m.strip()]
    unknown = [m for m in methods if m not in METHODS]
    if unknown:
        raise UsageError(
            f"unknown method(s) {', '.join(unknown)}; poem compare runs {', '.join(METHODS)}"
        )
    own = {}
    for item in a.config_for:
        method, sep, file = item.partition('=')
        if not sep or method not in METHODS:
            raise UsageError(
                f'--config-for takes METHOD=FILE with METHOD one of {", ".join(METHODS)}, got'
                f' {item!r}'
            )
        own[method] = Path(file)
    from poem_ros.settings import packaged_config
    default = a.config if a.config is not None else packaged_config('pendulum.yaml')
    configs = {m: own.get(m, default) for m in methods}
    from poem_ros.scale.sweep import common_score
    for m in methods:
        _config(configs[m])
    score = common_score(methods, configs)
    datasets: dict[str, Path] = {}
    for bag in a.data:
        if not bag.exists():
            raise UsageError(f'bag not found: {bag}')
        folder = _dataset_name(bag)
        name, i = folder, 2
        while name in datasets:
            name, i = f'{folder}-{i}', i + 1
        datasets[name] = bag
    result = _run_compare(
        a, datasets, methods, list(range(a.seeds)), configs, score, a.iterations, None, False
    )
    return _report_compare(result, a)


def _dataset_name(bag: Path) -> str:
    """
    Return the name a compare gives a bag: its folder's, as one plain path component.

    ``..`` or ``.`` name no folder of their own: the absolute path's last folder stands in (and
    'dataset' for ``/`` or a name that is no plain folder name), so a dataset's runs stay under
    OUT/runs.
    """
    import os
    name = Path(os.path.abspath(bag)).name
    return name if plain_name(name) else 'dataset'


MAX_RESULT_BYTES = 64 << 20
"""The largest compare.json `poem compare --merge` reads (a sweep of thousands of cells: MBs)."""


def _is_number(value: Any) -> bool:
    """Whether a JSON value is a number (``true`` is not)."""
    return isinstance(value, (int, float)) and not isinstance(value, bool)


def _cell_problem(cell: Any, score: str) -> str | None:
    """Return what keeps a compare.json cell from being merged, or None."""
    if not isinstance(cell, dict):
        return f'a cell is a {type(cell).__name__}, not a mapping'
    if not (isinstance(cell.get('dataset'), str) and isinstance(cell.get('method'), str)
            and isinstance(cell.get('seed'), int) and not isinstance(cell.get('seed'), bool)):
        return 'a cell lacks its dataset, method or seed'
    if 'error' in cell:
        return None if isinstance(cell['error'], str) else 'a failed cell has no error line'
    figures = [score, 'gradient_steps', 'wall_s', 'peak_mb']
    figures += [k for k in cell if k.startswith('gym_mean_')]
    bad = [k for k in figures if not _is_number(cell.get(k))]
    return f"a cell's {bad[0]} is not a number" if bad else None


def _result_problem(result: Any) -> str | None:
    """Return what keeps a parsed compare.json from being merged, or None."""
    if not isinstance(result, dict):
        return f'it holds a {type(result).__name__}, not a mapping'
    score, methods, datasets = result.get('score'), result.get('methods'), result.get('datasets')
    if not isinstance(score, str) or not score:
        return 'it names no score'
    if not isinstance(methods, list) or not all(isinstance(m, str) for m in methods):
        return 'its methods are not a list of names'
    if not isinstance(datasets, dict) or not all(isinstance(v, str) for v in datasets.values()):
        return 'its datasets are not a mapping of names to bags'
    if not isinstance(result.get('cells'), list):
        return 'it has no list of cells'
    if not isinstance(result.get('threads', 0), int) or not isinstance(
        result.get('configs', {}), dict
    ):
        return 'its threads or configs are ill-typed'
    return next(filter(None, (_cell_problem(c, score) for c in result['cells'])), None)


def _compare_result(path: Path) -> dict[str, Any]:
    """
    Return an earlier compare.json for --merge, checked to be one.

    A file that is too large, not JSON, or not a compare's result is a UsageError naming it.
    """
    try:
        if path.stat().st_size > MAX_RESULT_BYTES:
            raise UsageError(
                f'{path} is larger than the {MAX_RESULT_BYTES >> 20} MiB a compare.json may be'
            )
        result = json.loads(path.read_bytes())
    except OSError as exc:
        raise UsageError(f'cannot read {path}: {exc.strerror}') from None
    except (ValueError, RecursionError) as exc:
        raise UsageError(f'{path} is not JSON: {" ".join(str(exc).split())[:200]}') from None
    problem = _result_problem(result)
    if problem:
        raise UsageError(f'{path} is not the compare.json of a poem compare or sweep: {problem}')
    return result


def _check_engine_options(a: argparse.Namespace) -> None:
    """Refuse engine options that cannot work, before anything is written."""
    from poem_ros.scale.engine import resolve_engine
    resolve_engine(a.engine, a.address, a.cpus_per_trial, a.threads)


def _engine(a: argparse.Namespace, log: Any) -> Any:
    """Return the engine the command's options name (Ray joined or started here)."""
    from poem_ros.scale.engine import make_engine
    return make_engine(a.engine, a.address, a.cpus_per_trial, a.threads, log)


def _run_compare(
    a: argparse.Namespace,
    datasets: dict[str, Path],
    methods: list[str],
    seeds: list[int],
    configs: dict[str, Path],
    score: str,
    iterations: int | None,
    variants: dict[str, dict[str, Any]] | None,
    resume: bool,
) -> dict[str, Any]:
    """compare() on the command's engine, with a progress bar over its trials."""
    from poem_ros.cli.progress import Progress
    from poem_ros.report.compare import compare
    total = len(datasets) * len(methods) * len(seeds) * len(variants or {'': {}})
    bar = Progress(total, f'poem {a.command}', 'trial', quiet=a.quiet or a.json)
    try:
        engine = _engine(a, bar.write)
        return compare(
            datasets,
            methods,
            seeds,
            configs,
            a.out,
            score,
            iterations,
            a.threads,
            bar.write,
            engine,
            variants,
            resume,
            lambda done, _, figures: bar.update(done, figures),
        )
    finally:
        bar.close()


def _cmd_sweep(a: argparse.Namespace) -> int:
    from poem_ros.scale.sweep import common_score, load_spec
    _references(a.reference)
    _check_engine_options(a)
    spec = load_spec(a.spec)
    score = common_score(spec.methods, spec.configs)
    stored = a.out / 'sweep.yaml'
    text = a.spec.read_bytes()
    if a.resume:
        if not stored.is_file():
            raise UsageError(
                f'{a.out} holds no sweep to resume (no sweep.yaml); run it without --resume'
            )
        if stored.read_bytes() != text:
            raise UsageError(
                f'{a.spec} differs from the spec {a.out} was started with ({stored}); resume with'
                ' that one or give a fresh --out'
            )
    elif stored.exists():
        raise UsageError(
            f'{a.out} holds a sweep already; add --resume to continue it, or give a fresh --out'
        )
    a.out.mkdir(parents=True, exist_ok=True)
    stored.write_bytes(text)
    result = _run_compare(
        a,
        spec.datasets,
        spec.methods,
        spec.seeds,
        spec.configs,
        score,
        spec.iterations,
        spec.variants,
        a.resume,
    )
    return _report_compare(result, a)


def _references(items: list[str]) -> dict[str, float]:
    """Return --reference LABEL=SCORE items as a dict; a malformed one is a usage error."""
    out: dict[str, float] = {}
    for item in items:
        label, _, value = item.rpartition('=')
        try:
            score = float(value)
        except ValueError:
            label = ''
        if not label.strip():
            raise UsageError(f'--reference takes LABEL=SCORE, e.g. "DP oracle=-301", got {item!r}')
        out[label.strip()] = score
    return out


def _report_compare(result: dict[str, Any], a: argparse.Namespace) -> int:
    """Write OUT/compare.md and compare.png and print the table (or its JSON)."""
    from poem_ros.report.compare import markdown_table, plot_compare
    references = _references(a.reference)
    table = markdown_table(result, references)
    (a.out / 'compare.md').write_text(table)
    plot = plot_compare(result, a.out / 'compare.png', references)
    if a.json:
        print(json.dumps(result['table'], default=float))
    else:
        print(table, end='')
        print(f'wrote {a.out / "compare.json"}, {a.out / "compare.md"}, {plot}')
    return 0


def _cmd_reproduce(a: argparse.Namespace) -> int:
    _limit_threads()
    from dataclasses import replace

    from poem_ros.cli.progress import Progress
    from poem_ros.report.reproduce import report_steps, reproduce, Sizes
    sizes = Sizes.quick() if a.quick else Sizes()
    if a.seeds is not None:
        sizes = replace(sizes, seeds=a.seeds)
    bar = Progress(report_steps(sizes), 'poem reproduce', 'step', quiet=a.quiet or a.json)

    def log(message: str) -> None:
        bar.write(f'reproduce: {message}')
        bar.update(bar.done + 1)

    try:
        summary = reproduce(a.out, sizes, log, _engine(a, bar.write))
    finally:
        bar.close()
    if a.json:
        print(json.dumps(summary, default=float))
    else:
        print(
            f"wrote {a.out / 'summary.md'}, {a.out / 'summary.json'} and {len(summary['figures'])}"
            f" figures in {summary['seconds']:.0f} s"
        )
    return 0


def _cmd_demo(a: argparse.Namespace) -> int:
    import time

    from poem_ros.cli.demo import demo_config, run_demo
    cfg = demo_config(a.config, a.iterations)
    out = a.out or Path('runs') / f"demo-{time.strftime('%Y%m%d-%H%M%S')}"
    if out.exists() and any(out.iterdir()):
        raise RunError(f'demo directory {out} exists and is not empty; choose another --out')
    log = (lambda _: None) if a.json else (lambda m: print(m, flush=True))
    result = run_demo(
        cfg,
        out,
        a.data,
        a.episodes,
        a.steps,
        a.seed,
        a.realtime,
        a.timeout,
        log,
        rounds=a.rounds,
        explore_episodes=a.explore_episodes,
        explore_std=a.explore_std,
    )
    if a.json:
        print(json.dumps(result, default=float))
        return 0
    key = next(k for k in result['closed_loop'] if k not in ('episodes', 'returns'))
    print(
        f"demo: closed-loop {key} over topics: {result['closed_loop'][key]:.2f} (offline poem"
        f" evaluate of the same actor: {result['offline'].get(key, float('nan')):.2f}, difference"
        f" {result['agreement']:.2g})"
    )
    for row in result.get('rounds', []):
        print(
            f"demo: round {row['round']}: {row['transitions']} transitions, closed-loop {key}"
            f" {row['closed_loop']:.2f} (offline {row['offline'].get(key, float('nan')):.2f}),"
            f" {row['run']}"
        )
    print(
        f"demo: run {result['run']}, deployed bag {result['deployed_bag']}, summary"
        f" {out / 'demo.json'}"
    )
    return 0


COMMANDS = {
    'generate': _cmd_generate,
    'fit': _cmd_fit,
    'evaluate': _cmd_evaluate,
    'value': _cmd_value,
    'gradcheck': _cmd_gradcheck,
    'bench': _cmd_bench,
    'bag': _cmd_bag,
    'config': _cmd_config,
    'demo': _cmd_demo,
    'compare': _cmd_compare,
    'reproduce': _cmd_reproduce,
    'sweep': _cmd_sweep,
}

_NOISY = r'(torch|gymnasium|d3rlpy|sklearn)(\.|$)'
"""Third-party modules whose UserWarnings (deprecations, export notes) are not the user's to act
on."""


def _one_line(exc: BaseException) -> str:
    """Return the first line of an exception's message, or its type name."""
    text = str(exc).strip()
    return text.splitlines()[0] if text else type(exc).__name__


def _silence_stdout() -> None:
    """
    Point stdout at /dev/null.

    The interpreter's last flush then cannot hit the closed pipe again.
    """
    import os
    devnull = os.open(os.devnull, os.O_WRONLY)
    os.dup2(devnull, sys.stdout.fileno())


def main(argv: list[str] | None = None) -> int:
    """Entry point of the `poem` console script."""
    args = build_parser().parse_args(argv)
    warnings.filterwarnings('ignore', category=UserWarning, module=_NOISY)
    logging.basicConfig(level=logging.WARNING, format='poem: warning: %(message)s')
    try:
        return COMMANDS[args.command](args)
    except KeyboardInterrupt:
        print('poem: interrupted', file=sys.stderr)
        return 130
    except BrokenPipeError:
        _silence_stdout()
        return 141
    except PoemError as exc:
        print(f'poem: error: {_one_line(exc)}', file=sys.stderr)
        return 2


if __name__ == '__main__':
    raise SystemExit(main())
