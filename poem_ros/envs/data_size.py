"""How much memory generated data needs, checked before anything is simulated."""

from __future__ import annotations

import math
import os
from pathlib import Path
from typing import TYPE_CHECKING

from poem_ros.envs.systems import make_system
from poem_ros.errors import UsageError

if TYPE_CHECKING:
    from poem_ros.envs.settings import ReadsSystemSections

__all__ = ['TRANSITION_BYTES', 'available_memory', 'check_memory', 'check_generated']

TRANSITION_BYTES = 32
"""
Memory per number of one generated transition, while it is simulated and written to its bag.

A pendulum transition (2 + 1 + 1 + 2 numbers and its flags) measured about 225 bytes on a grid
and 100 in episodes: 32 bytes a number over 2·ds + da + 4 numbers bounds both.
"""


def available_memory() -> int:
    """Return the bytes of memory the kernel says are available now (its total where unknown)."""
    try:
        for line in Path('/proc/meminfo').read_text().splitlines():
            if line.startswith('MemAvailable:'):
                return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    return os.sysconf('SC_PAGE_SIZE') * os.sysconf('SC_PHYS_PAGES')


def check_memory(what: str, transitions: int, state_dim: int, action_dim: int) -> None:
    """
    Refuse to generate data that cannot fit in memory, before anything is allocated.

    'the grid needs 2.3e+03 GB for 1e+10 transitions (more than the 12.1 GB available)'.
    """
    need = transitions * TRANSITION_BYTES * (2 * state_dim + action_dim + 4)
    have = available_memory()
    if need > have:
        raise UsageError(
            f'{what} needs {need / 1e9:.3g} GB for {transitions:.3g} transitions (more than the'
            f' {have / 1e9:.3g} GB of memory available)'
        )


def check_generated(
    cfg: ReadsSystemSections, grid: tuple[int, ...] | None, episodes: int | None, steps: int | None
) -> None:
    """
    Refuse data that cannot fit in memory, before it is simulated.

    A grid, or episodes × steps (default cfg.data's), as :func:`poem_ros.envs.generators.generate`
    takes them.
    """
    system = make_system(cfg)
    dims = system.state_dim, system.action_dim
    if grid is not None:
        check_memory('the grid', math.prod(grid), *dims)
        return
    n = cfg.data.episodes if episodes is None else episodes
    t = cfg.data.steps if steps is None else steps
    check_memory(f'the data ({n} episodes of {t} steps)', n * t, *dims)
