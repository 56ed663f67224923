"""
`poem sweep SPEC.yaml`.

A grid over datasets × methods × config variants × seeds, read from a YAML spec.

A spec (paths relative to the spec file)::

    # name: bag; or a list of bags, each named by its folder
    datasets: {grid: data/grid, random: data/random}
    methods: [averager, poem]
    seeds: 4                          # 0 … 3, or a list
    config: config/pendulum.yaml      # every method's file (default: the shipped pendulum)
    configs: {iql: config/iql.yaml}   # a method's own file
    variants:                         # config overrides, each a column of its own
      k100: {mixture.components: [100]}
      k300: {mixture.components: [300]}
    iterations: 200                   # optional: optimizer.iterations of every fit

Dataset and variant names become folders under OUT/runs: each is one plain path component
(no '/', not starting with '.'); a bag named by its folder is given that folder's name.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
import re
from typing import Any

from poem_ros.bounded_yaml import load_yaml
from poem_ros.envs.systems import make_system
from poem_ros.errors import ConfigError, UsageError
from poem_ros.learn.settings import METHODS
from poem_ros.schema import flatten, key_bounds, out_of_range, SEED_MAX, unflatten
from poem_ros.settings import load_setup, packaged_config, Setup

__all__ = ['SweepSpec', 'load_spec', 'common_score', 'plain_name', 'SPEC_KEYS', 'MAX_SEEDS',
           'MAX_TRIALS']

SPEC_KEYS = ('datasets', 'methods', 'seeds', 'config', 'configs', 'variants', 'iterations')

MAX_SEEDS = 1000
"""Seeds a sweep (or a compare) runs per cell at most."""

MAX_TRIALS = 100_000
"""Trials (datasets × methods × variants × seeds) a sweep runs at most."""

_PLAIN = re.compile(r'[^./\x00-\x1f\x7f][^/\x00-\x1f\x7f]{0,99}')
"""One path component of at most 100 characters: no '/', no control character, no leading '.'."""


@dataclass(frozen=True)
class SweepSpec:
    """What a sweep runs: resolved paths, methods, seeds, variants as nested override trees."""

    datasets: dict[str, Path]
    methods: list[str]
    seeds: list[int]
    configs: dict[str, Path]
    variants: dict[str, dict[str, Any]] = field(default_factory=lambda: {'': {}})
    iterations: int | None = None


def plain_name(name: str) -> bool:
    """
    Return whether ``name`` is one plain path component.

    What a folder under OUT/runs may be named: no '/', no control character, no leading '.'
    (so neither '..' nor a hidden folder), at most 100 characters.
    """
    return _PLAIN.fullmatch(name) is not None


def _folder_name(bag: Path) -> str:
    """Return a bag's folder name as a plain name ('/' and the like: 'dataset')."""
    name = bag.name.lstrip('.')
    return re.sub(r'[\x00-\x1f\x7f]', '_', name)[:100] or 'dataset'


def _datasets(value: Any, base: Path) -> dict[str, Path]:
    """
    Return name → bag from a mapping or a list (named by folder); every bag must exist.

    A given name must be :func:`plain_name`: it is the folder of the dataset's runs.
    """
    if isinstance(value, dict):
        items = list(value.items())
    elif isinstance(value, list) or value is None:
        items = [(None, v) for v in value or []]
    else:
        raise UsageError('sweep spec: datasets must map names to bags, or list bags')
    out: dict[str, Path] = {}
    for name, raw in items:
        if name is not None and not plain_name(str(name)):
            raise UsageError(
                f'sweep spec: dataset name {str(name)!r} must be one plain folder name (no "/",'
                ' not starting with "."): it names the folder of its runs under OUT/runs'
            )
        if not isinstance(raw, str):
            raise UsageError(f'sweep spec: dataset {name!r} must be a bag path, got {raw!r}')
        bag = (base / raw).resolve()
        if not bag.exists():
            raise UsageError(f'sweep spec: dataset bag not found: {bag}')
        label, i = str(name) if name is not None else _folder_name(bag), 2
        while label in out:
            label, i = f'{_folder_name(bag)}-{i}', i + 1
        out[label] = bag
    if not out:
        raise UsageError('sweep spec: datasets names no bag')
    return out


def _integer(value: Any) -> bool:
    """Whether a YAML value is an integer (``true`` is not)."""
    return isinstance(value, int) and not isinstance(value, bool)


def _seeds(value: Any) -> list[int]:
    """``N`` (0 … N-1) or a list of distinct seeds (0 … 2³² - 1), :data:`MAX_SEEDS` at most."""
    if not _integer(value) and not isinstance(value, list):
        raise UsageError(f'sweep spec: seeds must be a count or a list of integers, got {value!r}')
    count = value if _integer(value) else len(value)
    if count > MAX_SEEDS:
        raise UsageError(f'sweep spec: {count} seeds, more than the {MAX_SEEDS} a sweep runs')
    seeds = list(range(value)) if _integer(value) else value
    if (
        not seeds
        or not all(_integer(s) and 0 <= s <= SEED_MAX for s in seeds)
        or len(set(seeds)) != len(seeds)
    ):
        raise UsageError(
            'sweep spec: seeds must be a positive count or distinct integers from 0 to'
            f' {SEED_MAX}, got {value!r}'
        )
    return seeds


def _variants(value: Any) -> dict[str, dict[str, Any]]:
    """
    Return name → nested override tree (dotted keys or nested maps).

    none: the configs as they are.
    """
    if not value:
        return {'': {}}
    if not isinstance(value, dict):
        raise UsageError('sweep spec: variants must map a name to config overrides')
    out = {}
    for name, over in value.items():
        label = str(name)
        if not plain_name(label) or not isinstance(over, dict):
            raise UsageError(
                f'sweep spec: variant {name!r} needs a plain name (one folder name: no "/", not'
                ' starting with ".") and a mapping of config keys'
            )
        try:
            out[label] = unflatten(flatten(over))
        except ConfigError as exc:
            raise UsageError(f'sweep spec: variant {label!r}: {exc}') from None
    return out


def _path(value: Any, what: str, base: Path) -> Path:
    """Return a spec's file path (relative to the spec) as an absolute one; it must be text."""
    if not isinstance(value, str) or not value:
        raise UsageError(f'sweep spec: {what} must be a file path, got {value!r}')
    return (base / value).resolve()


def _iterations(value: Any) -> int | None:
    """Return the spec's ``iterations`` (optimizer.iterations of every fit, in its range)."""
    if value is None:
        return None
    if not _integer(value):
        raise UsageError(f'sweep spec: iterations must be a positive integer, got {value!r}')
    problem = out_of_range(value, key_bounds(Setup, 'optimizer.iterations'))
    if problem:
        raise UsageError(f'sweep spec: iterations {problem}')
    return value


def load_spec(path: Path) -> SweepSpec:
    """
    Read and check a sweep spec.

    Unknown keys, missing bags, unknown methods and bad overrides are refused.
    """
    try:
        doc = load_yaml(path.read_bytes(), f'sweep spec {path}')
    except OSError as exc:
        raise UsageError(f'cannot read sweep spec {path}: {exc.strerror}') from exc
    except ConfigError as exc:
        raise UsageError(str(exc)) from None
    if not isinstance(doc, dict):
        raise UsageError(f'sweep spec {path} must be a mapping with {", ".join(SPEC_KEYS)}')
    unknown = sorted(str(k) for k in set(doc) - set(SPEC_KEYS))
    if unknown:
        raise UsageError(
            f"sweep spec: unknown key(s) {', '.join(unknown)}; a spec has {', '.join(SPEC_KEYS)}"
        )
    base = path.resolve().parent
    listed = doc.get('methods') or []
    methods = [str(m) for m in listed] if isinstance(listed, list) else []
    bad = [m for m in methods if m not in METHODS]
    if not methods or bad:
        raise UsageError(f"sweep spec: methods must list some of {', '.join(METHODS)}"
                         + (f" (unknown: {', '.join(bad)})" if bad else ''))
    default = (
        _path(doc['config'], 'config', base)
        if doc.get('config') is not None
        else packaged_config('pendulum.yaml')
    )
    given = doc.get('configs') or {}
    if not isinstance(given, dict):
        raise UsageError('sweep spec: configs must map a method to its config file')
    own = {str(m): _path(f, f'configs.{m}', base) for m, f in given.items()}
    stray = sorted(set(own) - set(methods))
    if stray:
        raise UsageError(
            f"sweep spec: configs names method(s) the sweep does not run: {', '.join(stray)}"
        )
    configs = {m: own.get(m, default) for m in methods}
    variants = _variants(doc.get('variants'))
    iterations = _iterations(doc.get('iterations'))
    datasets, seeds = _datasets(doc.get('datasets'), base), _seeds(doc.get('seeds', 1))
    trials = len(datasets) * len(methods) * len(variants) * len(seeds)
    if trials > MAX_TRIALS:
        raise UsageError(
            f'sweep spec: {trials} trials (datasets x methods x variants x seeds), more than the'
            f' {MAX_TRIALS} a sweep runs'
        )
    for m in methods:
        for name, tree in variants.items():
            try:
                load_setup(configs[m]).override(tree)
            except ConfigError as exc:
                raise UsageError(f'sweep spec: variant {name!r} for {m}: {exc}') from exc
    return SweepSpec(datasets, methods, seeds, configs, variants, iterations)


def common_score(methods: list[str], configs: dict[str, Path]) -> str:
    """
    Return the score every method's config judges by (the key of `poem evaluate`'s output).

    They must share a system.
    """
    first = load_setup(configs[methods[0]])
    score = make_system(first).score()
    for m in methods:
        setup = load_setup(configs[m])
        if setup.system != first.system or make_system(setup).score() != score:
            raise UsageError(
                f'{configs[m]} configures another system (or score) than {configs[methods[0]]}'
            )
    return score
