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
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from poem_ros.errors import ConfigError, UsageError
from poem_ros.settings import flatten, load_setup, METHODS, packaged_config, unflatten
import yaml

__all__ = ['SweepSpec', 'load_spec', 'common_score', 'SPEC_KEYS']

SPEC_KEYS = ('datasets', 'methods', 'seeds', 'config', 'configs', 'variants', 'iterations')


@dataclass(frozen=True)
class SweepSpec:
    """What a sweep runs: resolved paths, methods, seeds, variants as nested override trees."""

    datasets: dict[str, Path]
    methods: list[str]
    seeds: list[int]
    configs: dict[str, Path]
    variants: dict[str, dict[str, Any]] = field(default_factory=lambda: {'': {}})
    iterations: int | None = None


def _datasets(value: Any, base: Path) -> dict[str, Path]:
    """Return name → bag from a mapping or a list (named by folder); every bag must exist."""
    items = value.items() if isinstance(value, dict) else ((None, v) for v in (value or []))
    out: dict[str, Path] = {}
    for name, raw in items:
        bag = (base / str(raw)).resolve()
        if not bag.exists():
            raise UsageError(f'sweep spec: dataset bag not found: {bag}')
        label, i = str(name) if name is not None else bag.name, 2
        while label in out:
            label, i = f'{bag.name}-{i}', i + 1
        out[label] = bag
    if not out:
        raise UsageError('sweep spec: datasets names no bag')
    return out


def _seeds(value: Any) -> list[int]:
    """``N`` (0 … N-1) or a list of distinct non-negative integers."""
    if isinstance(value, bool) or value is None:
        raise UsageError('sweep spec: seeds must be a count or a list of integers')
    seeds = list(range(value)) if isinstance(value, int) else list(value)
    if (
        not seeds
        or not all(isinstance(s, int) and not isinstance(s, bool) and s >= 0 for s in seeds)
        or len(set(seeds)) != len(seeds)
    ):
        raise UsageError(
            'sweep spec: seeds must be a positive count or distinct non-negative integers, got'
            f' {value!r}'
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
        if not label or '/' in label or label.startswith('.') or not isinstance(over, dict):
            raise UsageError(
                f'sweep spec: variant {name!r} needs a plain name and a mapping of config keys'
            )
        out[label] = unflatten(flatten(over))
    return out


def load_spec(path: Path) -> SweepSpec:
    """
    Read and check a sweep spec.

    Unknown keys, missing bags, unknown methods and bad overrides are refused.
    """
    try:
        doc = yaml.safe_load(path.read_text())
    except OSError as exc:
        raise UsageError(f'cannot read sweep spec {path}: {exc.strerror}') from exc
    except yaml.YAMLError as exc:
        raise UsageError(f'sweep spec {path} is not YAML: {exc}') from exc
    if not isinstance(doc, dict):
        raise UsageError(f'sweep spec {path} must be a mapping with {", ".join(SPEC_KEYS)}')
    unknown = sorted(set(doc) - set(SPEC_KEYS))
    if unknown:
        raise UsageError(
            f"sweep spec: unknown key(s) {', '.join(unknown)}; a spec has {', '.join(SPEC_KEYS)}"
        )
    base = path.resolve().parent
    methods = [str(m) for m in (doc.get('methods') or [])]
    bad = [m for m in methods if m not in METHODS]
    if not methods or bad:
        raise UsageError(f"sweep spec: methods must list some of {', '.join(METHODS)}"
                         + (f" (unknown: {', '.join(bad)})" if bad else ''))
    default = (
        (base / doc['config']).resolve() if doc.get('config') else packaged_config('pendulum.yaml')
    )
    own = {str(m): (base / str(f)).resolve() for m, f in (doc.get('configs') or {}).items()}
    stray = sorted(set(own) - set(methods))
    if stray:
        raise UsageError(
            f"sweep spec: configs names method(s) the sweep does not run: {', '.join(stray)}"
        )
    configs = {m: own.get(m, default) for m in methods}
    variants = _variants(doc.get('variants'))
    for m in methods:
        for name, tree in variants.items():
            try:
                load_setup(configs[m]).override(tree)
            except ConfigError as exc:
                raise UsageError(f'sweep spec: variant {name!r} for {m}: {exc}') from exc
    iterations = doc.get('iterations')
    if iterations is not None and (
        not isinstance(iterations, int) or isinstance(iterations, bool) or iterations < 1
    ):
        raise UsageError(f'sweep spec: iterations must be a positive integer, got {iterations!r}')
    return SweepSpec(
        _datasets(doc.get('datasets'), base),
        methods,
        _seeds(doc.get('seeds', 1)),
        configs,
        variants,
        iterations,
    )


def common_score(methods: list[str], configs: dict[str, Path]) -> str:
    """
    Return the score every method's config judges by (the key of `poem evaluate`'s output).

    They must share a system.
    """
    from poem_ros.envs.systems import make_system
    first = load_setup(configs[methods[0]])
    score = make_system(first).score(first)
    for m in methods:
        setup = load_setup(configs[m])
        if setup.system != first.system or make_system(setup).score(setup) != score:
            raise UsageError(
                f'{configs[m]} configures another system (or score) than {configs[methods[0]]}'
            )
    return score
