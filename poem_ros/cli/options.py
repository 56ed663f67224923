"""
The `poem` command's argument types and shared options.

Every number an option takes is parsed by a bounded type: finite and within the range of the
settings key it stands for, so an option and its key agree.
"""

from __future__ import annotations

import argparse
from collections.abc import Callable
from pathlib import Path
from typing import Any, NoReturn

from poem_ros.scale.sweep import MAX_SEEDS
from poem_ros.schema import key_bounds, out_of_range, SEED_MAX
from poem_ros.settings import Setup

__all__ = ['Parser', 'integers', 'grid', 'number', 'engine_options', 'SEED', 'SEEDS', 'THREADS',
           'SECONDS', 'EPISODES', 'STEPS', 'ITERATIONS', 'MAX_HZ', 'MAX_SECONDS']


class Parser(argparse.ArgumentParser):
    """An ArgumentParser (also of every subcommand) whose usage errors are one line on stderr."""

    def error(self, message: str) -> NoReturn:
        """Print `<prog>: error: <message> (see <prog> --help)` and exit 2."""
        self.exit(2, f"{self.prog}: error: {' '.join(message.split())} (see {self.prog} --help)\n")


def integers(text: str, sep: str) -> list[int] | None:
    """'50x50x3' (sep 'x') or '1000,4000' (sep ',') as integers; None if any part is not one."""
    parts = [p.strip() for p in text.lower().split(sep) if p.strip()]
    if not parts or not all(p.isascii() and p.isdigit() for p in parts):
        return None
    try:
        return [int(p) for p in parts]
    except ValueError:  # more digits than Python converts (4300)
        return None


def grid(text: str) -> tuple[int, ...]:
    """'50x50x3' → (50, 50, 3), each size within data.grid's range."""
    values = integers(text, 'x')
    if values is None:
        raise argparse.ArgumentTypeError(f'grid must look like 50x50x3, got {text!r}')
    shape = tuple(values)
    if len(shape) != 3 or min(shape) < 1:
        raise argparse.ArgumentTypeError(
            f'grid needs three positive sizes (angles x velocities x actions), got {text!r}'
        )
    bounds = key_bounds(Setup, 'data.grid')
    problem = next(filter(None, (out_of_range(n, bounds) for n in shape)), None)
    if problem:
        raise argparse.ArgumentTypeError(f'each size of the grid {problem}')
    return shape


def number(kind: type, key: str | None = None, **bounds: float) -> Callable[[str], Any]:
    """
    Return an argparse type: the text as ``kind`` (int or float), finite and within bounds.

    The bounds are those of the settings key ``key`` (so an option and the key it stands for agree)
    and any given here (minimum, above, maximum, below, as :func:`~poem_ros.schema.setting`
    takes them).
    """
    limits = {**(key_bounds(Setup, key) if key else {}), **bounds}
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


MAX_SECONDS = 7 * 86400.0
"""The longest duration or timeout an option takes: a week."""

MAX_HZ = 1.0e6
"""The highest rate an option takes (messages per second)."""

SEED = number(int, minimum=0, maximum=SEED_MAX)
SEEDS = number(int, minimum=1, maximum=MAX_SEEDS)
THREADS = number(int, minimum=1, maximum=1024)
SECONDS = number(float, above=0.0, maximum=MAX_SECONDS)
EPISODES = number(int, 'data.episodes')
STEPS = number(int, 'data.steps')
ITERATIONS = number(int, 'optimizer.iterations')
TRANSITIONS = number(int, minimum=1, maximum=10**8)
NOISE = number(float, minimum=0.0, maximum=1e6)


def engine_options(p: argparse.ArgumentParser, threads_help: str) -> None:
    """
    Add the options of the commands that run many fits.

    --engine, --address, --cpus-per-trial, --threads, --quiet and --cache.
    """
    p.add_argument(
        '--cache',
        type=Path,
        metavar='DIR',
        help=(
            "where each bag's transitions are kept once read, so that the trials read every bag"
            ' once (poem fit --cache; default OUT/bag-cache; none: every trial reads every bag)'
        ),
    )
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
        type=THREADS,
        default=1,
        help='ray: CPUs (and torch threads) of each fit (default 1)',
    )
    p.add_argument('--threads', type=THREADS, default=2, help=threads_help)
    p.add_argument(
        '--quiet',
        action='store_true',
        help=(
            'no progress bar and no per-trial lines (a bar on a terminal, '
            'a line every 10 s in a log)'
        ),
    )
