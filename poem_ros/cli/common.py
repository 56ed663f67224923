"""What every `poem` verb shares: loading the config, printing results, reading bags with bars."""

from __future__ import annotations

import argparse
from collections.abc import Callable
import json
from pathlib import Path
from typing import Any, TYPE_CHECKING

from poem_ros.bags import read_transitions
from poem_ros.cli.progress import Progress
from poem_ros.errors import ConfigError
from poem_ros.settings import load_setup

if TYPE_CHECKING:
    from poem_ros.core.dataset import Transitions
    from poem_ros.settings import Setup

__all__ = ['load_config', 'emit', 'progress_lines', 'read_bags', 'BIG_BAG', 'add_cache_option',
           'CACHE_HELP']

CACHE_HELP = (
    'keep the transitions read from each bag under DIR (Arrow IPC, one file a bag) and take them'
    " from there while the bag's files and the reading settings (system, topics, data, sim,"
    ' initial_state) are unchanged; a cache that is not current is refused in one warning and'
    ' the bag read again'
)

BIG_BAG = 100_000
"""Messages from which reading a bag gets a progress bar of its own."""


def load_config(path: Path | None, system: str | None = None) -> Setup:
    """Load the config; a positional system overrides the default system but never a file's."""
    cfg = load_setup(path)
    if system is not None and cfg.system.name != system:
        if path is not None:
            raise ConfigError(f"{path} configures system '{cfg.system.name}', not '{system}'")
        cfg = load_setup(None, overrides={'system': {'name': system}})
    return cfg


def emit(obj: dict[str, Any], as_json: bool) -> None:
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


def progress_lines(as_json: bool) -> Callable[[str], None]:
    """Return where a long command's progress lines go: stdout, or nowhere when it prints JSON."""
    return (lambda _: None) if as_json else (lambda m: print(m, flush=True))


def add_cache_option(p: argparse.ArgumentParser) -> None:
    """Add --cache DIR (:data:`CACHE_HELP`)."""
    p.add_argument('--cache', type=Path, metavar='DIR', help=CACHE_HELP)


def read_bags(paths: list[Path], cfg: Setup, quiet: bool = False,
              cache: Path | None = None) -> Transitions:
    """
    Read the transitions of the bags, with a progress bar for each big bag (none when quiet).

    ``cache``: the folder of --cache (none: every bag is read).
    """
    bars: dict[Path, Progress] = {}

    def progress(bag: Path, done: int, total: int) -> None:
        if quiet or total < BIG_BAG:
            return
        if bag not in bars:
            bars[bag] = Progress(total, f'reading {bag.name}', 'msg')
        bars[bag].update(done)
        if done >= total:
            bars[bag].close()

    return read_transitions(paths, cfg, progress, cache)
