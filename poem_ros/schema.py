"""
The settings engine: keys as fields of frozen section dataclasses, read from YAML trees.

A section is a frozen dataclass whose fields are other sections or values made by
:func:`setting` (a type, a default, a one-line description and the valid range or choices). This
module knows nothing of which sections exist: it builds any tree of them from a nested dict (an
unknown key, a wrong type and a value out of its range are one-line
:class:`~poem_ros.errors.ConfigError` naming the key), turns one back into a tree, a parameter file
or an annotated parameter file, and lists every dotted key with its type, bounds and description.
:mod:`poem_ros.settings` holds the aggregate of every section and the checks across them.
"""

from __future__ import annotations

import dataclasses
from dataclasses import field, fields
import inspect
import math
import types
import typing
from typing import Any

from poem_ros.errors import ConfigError
import yaml

__all__ = [
    'SEED_MAX',
    'BIG',
    'setting',
    'build',
    'tree_of',
    'merge_trees',
    'flatten',
    'unflatten',
    'out_of_range',
    'key_descriptions',
    'key_bounds',
    'key_types',
    'annotated_yaml',
    'dump_config',
    'dump_tree',
    'dump_parameters',
]

SEED_MAX = 2**32 - 1
"""Seeds are 0 … 2³² - 1: what numpy's generators and torch.manual_seed take whole."""

BIG = 1.0e6
"""
The bound on the magnitude of a physical constant, limit, target, weight or matrix entry.

Far beyond any real system's, small enough that the squares and products of a few stay finite.
"""


def setting(
    default: Any,
    doc: str,
    *,
    choices: tuple[Any, ...] | None = None,
    minimum: float | None = None,
    above: float | None = None,
    maximum: float | None = None,
    below: float | None = None,
    one_or_list: bool = False,
) -> Any:
    """
    Return a dataclass field with a default, a one-line description and its valid values.

    ``minimum``/``maximum`` are inclusive bounds, ``above``/``below`` exclusive ones; for a list
    they apply to every item. ``one_or_list``: a list key that also takes one item given alone
    (``components: 100`` is ``[100]``). Lists are stored as tuples so a section is immutable.
    """
    meta = {
        'help': doc,
        'choices': choices,
        'minimum': minimum,
        'above': above,
        'maximum': maximum,
        'below': below,
        'one_or_list': one_or_list,
    }
    if isinstance(default, list):
        default = tuple(default)
    return field(default=default, metadata=meta)


def _is_section(tp: Any) -> bool:
    """Whether a field type is a settings dataclass (a section) rather than a value."""
    return isinstance(tp, type) and dataclasses.is_dataclass(tp)


_HINTS: dict[type, dict[str, Any]] = {}


def _hints(cls: type) -> dict[str, Any]:
    """Return the resolved field types of a section class (cached)."""
    if cls not in _HINTS:
        _HINTS[cls] = typing.get_type_hints(cls)
    return _HINTS[cls]


def tree_of(obj: Any) -> dict[str, Any]:
    """Return a section object as a nested dict in field order, tuples as lists."""
    out: dict[str, Any] = {}
    for f in fields(obj):
        value = getattr(obj, f.name)
        if dataclasses.is_dataclass(value):
            out[f.name] = tree_of(value)
        else:
            out[f.name] = list(value) if isinstance(value, tuple) else value
    return out


def merge_trees(base: dict[str, Any], over: dict[str, Any]) -> dict[str, Any]:
    """Return ``over`` merged into a copy of ``base``, key by key (sections recursively)."""
    out = dict(base)
    for key, value in over.items():
        if isinstance(value, dict) and isinstance(out.get(key), dict):
            out[key] = merge_trees(out[key], value)
        else:
            out[key] = value
    return out


def _coerce_scalar(name: str, tp: Any, value: Any) -> Any:
    """
    Return a YAML scalar as the field's type, or raise a ConfigError naming the key.

    An integer is accepted for a number (ROS parameters are stricter: write 2.0 in a file a node
    reads).
    """
    if tp is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"config key '{name}' must be true or false, got {value!r}")
        return value
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(f"config key '{name}' must be a number, got {value!r}")
        return float(value)
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"config key '{name}' must be an integer, got {value!r}")
        return value
    if tp is str:
        if not isinstance(value, str):
            raise ConfigError(f"config key '{name}' must be a string, got {value!r}")
        return value
    raise TypeError(f'settings field {name} has an unsupported type {tp!r}')


def _coerce_list(name: str, item: Any, value: Any, one_or_list: bool) -> tuple[Any, ...]:
    """
    Return a YAML list as a tuple of the field's item type.

    A lone item of that type is a list of one where the field takes ``one_or_list``.
    """
    if one_or_list and not isinstance(value, (list, tuple)):
        try:
            return (_coerce_scalar(name, item, value),)
        except ConfigError:
            pass
    if not isinstance(value, (list, tuple)):
        raise ConfigError(f"config key '{name}' must be a list, got {value!r}")
    try:
        return tuple(_coerce_scalar(name, item, v) for v in value)
    except ConfigError:
        what = {float: 'numbers', int: 'integers', str: 'strings', bool: 'booleans'}[item]
        raise ConfigError(f"config key '{name}' must be a list of {what}, got {value!r}") from None


def _coerce(name: str, tp: Any, meta: typing.Mapping[str, Any], value: Any) -> Any:
    """Return a value as the field's type: scalars, tuples of scalars, or ``float | str``."""
    origin = typing.get_origin(tp)
    if origin is tuple:
        return _coerce_list(name, typing.get_args(tp)[0], value, bool(meta.get('one_or_list')))
    if origin in (typing.Union, types.UnionType):
        if isinstance(value, str):
            return value
        return _coerce_scalar(name, float, value)
    return _coerce_scalar(name, tp, value)


def _bound_text(bound: float) -> str:
    """Return a bound as written: an integer whole (2³² - 1 is 4294967295), a float by %g."""
    return str(bound) if isinstance(bound, int) else f'{bound:g}'


_BOUNDS = (
    ('minimum', lambda x, b: x >= b, 'at least'),
    ('above', lambda x, b: x > b, 'above'),
    ('maximum', lambda x, b: x <= b, 'at most'),
    ('below', lambda x, b: x < b, 'below'),
)
"""Each bound of :func:`setting`: its name, the test a value must pass, the word that says it."""


def out_of_range(value: float, bounds: typing.Mapping[str, Any]) -> str | None:
    """
    Return why a number breaks its bounds ('must be at most 10, got 20.0'), or None.

    ``bounds`` holds minimum/above/maximum/below as :func:`setting` takes them (a field's
    metadata, or :func:`key_bounds`); a float must also be finite.
    """
    shown = repr(value)
    if len(shown) > 40:  # a 400-digit integer
        shown = f'{shown[:12]}… ({len(shown)} digits)'
    if isinstance(value, float) and not math.isfinite(value):
        return f'must be finite, got {shown}'
    for bound, ok, word in _BOUNDS:
        b = bounds.get(bound)
        if b is not None and not ok(value, b):
            return f'must be {word} {_bound_text(b)}, got {shown}'
    return None


def _check_range(name: str, f: dataclasses.Field, value: Any) -> None:
    """Check a value against the field's choices and bounds, item by item for a list."""
    meta = f.metadata
    items = value if isinstance(value, tuple) else (value,)
    for v in items:
        if isinstance(v, str):
            if meta.get('choices') is not None and v not in meta['choices']:
                raise ConfigError(
                    f"config key '{name}' must be one of {', '.join(map(str, meta['choices']))}, "
                    f'got {v!r}'
                )
            continue
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            continue
        problem = out_of_range(v, meta)
        if problem:
            raise ConfigError(f"config key '{name}' {problem}")


def build(cls: type, tree: dict[str, Any], path: str = '') -> Any:
    """
    Return one section object from a (partial) nested tree, its missing keys at their defaults.

    An unknown key raises with the keys its section takes; ``path`` is the dotted prefix of the
    section's keys in messages.
    """
    hints = _hints(cls)
    names = {f.name: f for f in fields(cls)}
    for key in tree:
        if key not in names:
            where = path.rstrip('.') or 'top level'
            raise ConfigError(
                f"unknown config key '{path}{key}' ({where} takes: {', '.join(sorted(names))})"
            )
    values: dict[str, Any] = {}
    for key, value in tree.items():
        f, tp, name = names[key], hints[key], f'{path}{key}'
        if _is_section(tp):
            if not isinstance(value, dict):
                raise ConfigError(f"config key '{name}' must be a mapping")
            values[key] = build(tp, value, name + '.')
        else:
            values[key] = _coerce(name, tp, f.metadata, value)
            _check_range(name, f, values[key])
    return cls(**values)


def flatten(tree: dict[str, Any], prefix: str = '') -> dict[str, Any]:
    """
    Return a nested dict as dotted keys, as ROS parameters name them.

    A key given both dotted and nested (``optimizer.lr`` beside ``optimizer: {lr: ...}``) is a
    ConfigError: one of the two would be silently lost.
    """
    out: dict[str, Any] = {}
    for key, value in tree.items():
        name = f'{prefix}{key}'
        inner = flatten(value, name + '.') if isinstance(value, dict) else {name: value}
        twice = sorted(inner.keys() & out.keys())
        if twice:
            raise ConfigError(f"config key '{twice[0]}' is given twice (dotted and nested)")
        out.update(inner)
    return out


def unflatten(flat: dict[str, Any]) -> dict[str, Any]:
    """
    Return dotted keys as a nested dict.

    A key that is both a value and a section (``optimizer: 5`` beside ``optimizer.lr: 0.1``) is
    a ConfigError.
    """
    tree: dict[str, Any] = {}
    for name, value in flat.items():
        node = tree
        *parents, leaf = str(name).split('.')
        for i, p in enumerate(parents):
            node = node.setdefault(p, {})
            if not isinstance(node, dict):
                raise ConfigError(
                    f"config key '{'.'.join(parents[:i + 1])}' is given both as a value and as"
                    f" the section of '{name}'"
                )
        if leaf in node and (isinstance(node[leaf], dict) or isinstance(value, dict)):
            raise ConfigError(
                f"config key '{name}' is given both as a value and as a section"
            )
        node[leaf] = value
    return tree


def _range_text(meta: typing.Mapping[str, Any]) -> str:
    """Return a field's choices and bounds as help prints them ('a | b', '≥ 0, < 1'), or ''."""
    parts = []
    if meta.get('choices'):
        parts.append(' | '.join(map(str, meta['choices'])))
    for bound, sign in (('minimum', '≥'), ('above', '>'), ('maximum', '≤'), ('below', '<')):
        if meta.get(bound) is not None:
            parts.append(f'{sign} {_bound_text(meta[bound])}')
    return ', '.join(parts)


def _leaves(root: type) -> list[tuple[str, Any, dataclasses.Field]]:
    """Return every (dotted key, resolved type hint, field) under a section class, in order."""
    out: list[tuple[str, Any, dataclasses.Field]] = []

    def walk(cls: type, prefix: str) -> None:
        for f in fields(cls):
            tp = _hints(cls)[f.name]
            if _is_section(tp):
                walk(tp, f'{prefix}{f.name}.')
            else:
                out.append((f'{prefix}{f.name}', tp, f))
    walk(root, '')
    return out


def key_descriptions(root: type) -> dict[str, tuple[str, str]]:
    """
    Return every dotted key under ``root`` with its description and its choices or range.

    What help prints and what a node's parameter descriptors say.
    """
    return {key: (f.metadata['help'], _range_text(f.metadata)) for key, _, f in _leaves(root)}


def key_bounds(root: type, key: str) -> dict[str, float]:
    """
    Return the bounds set on a dotted numeric key under ``root`` (minimum/above/maximum/below).

    What :func:`out_of_range` checks a number against; the command line's options that set a key
    take the key's bounds from here.
    """
    for name, _, f in _leaves(root):
        if name == key:
            return {b: f.metadata[b] for b, _, _ in _BOUNDS if f.metadata.get(b) is not None}
    raise KeyError(key)


def key_types(root: type) -> dict[str, Any]:
    """
    Return every dotted key under ``root`` with its resolved type hint.

    ``bool``, ``int``, ``float``, ``str``, ``tuple[X, ...]`` or ``float | str``: what a node
    declares each parameter as.
    """
    return {key: tp for key, tp, _ in _leaves(root)}


def _yaml_value(value: Any) -> str:
    """Return one value as flow-style YAML on one line (tuples as lists)."""
    text = yaml.safe_dump(
        list(value) if isinstance(value, tuple) else value, default_flow_style=True, width=10_000
    )
    return text.strip().removesuffix('...').strip()


def annotated_yaml(settings: Any) -> str:
    """
    Return a section tree as a parameter file that says what each key is.

    Every section opens with its docstring's summary, every key ends with its description and
    range as a comment.
    """
    docs = key_descriptions(type(settings))
    lines = ['/**:', '  ros__parameters:']

    def walk(obj: Any, prefix: str, indent: int) -> None:
        pad = ' ' * indent
        for f in fields(obj):
            value = getattr(obj, f.name)
            if dataclasses.is_dataclass(value):
                summary = inspect.getdoc(type(value)).splitlines()[0]
                lines.append(f'{pad}{f.name}:  # {summary}')
                walk(value, f'{prefix}{f.name}.', indent + 2)
                continue
            help_, rng = docs[f'{prefix}{f.name}']
            lines.append(
                f"{pad}{f.name}: {_yaml_value(value)}  # {help_}{f' [{rng}]' if rng else ''}"
            )
    walk(settings, '', 4)
    return '\n'.join(lines) + '\n'


def dump_config(settings: Any) -> str:
    """
    Return a section tree as a parameter file (``/**: ros__parameters:``).

    Building the tree back (:func:`poem_ros.settings.setup_from_text` for a Setup) gives the same
    object.
    """
    return dump_tree(tree_of(settings))


def dump_tree(tree: dict[str, Any]) -> str:
    """Return a nested tree of keys as a parameter file: what :func:`dump_config` writes."""
    return yaml.safe_dump({'/**': {'ros__parameters': tree}}, sort_keys=False)


def dump_parameters(settings: Any) -> str:
    """
    Return a section tree as a ROS parameter file (``--params-file``).

    :func:`dump_config` without empty lists, which ROS cannot type; each dropped key must hold its
    default, so nothing changes.
    """
    flat, defaults = flatten(tree_of(settings)), flatten(tree_of(type(settings)()))
    empty = [k for k, v in flat.items() if isinstance(v, list) and not v]
    changed = [k for k in empty if defaults.get(k) != []]
    if changed:
        raise ConfigError(
            f'config key(s) {", ".join(changed)} are empty lists: ROS parameters cannot hold '
            'an empty list, so they cannot be passed to a node'
        )
    tree = unflatten({k: v for k, v in flat.items() if k not in empty})
    return yaml.safe_dump({'/**': {'ros__parameters': tree}}, sort_keys=False)
