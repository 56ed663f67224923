"""
Where a bag's files are and what its metadata.yaml says, checked before rosbags opens anything.

A bag is untrusted input: metadata.yaml is read with the bounded YAML loader from a regular file
only, and every field rosbags indexes, adds or sorts has its type checked, so a hostile bag is one
:class:`~poem_ros.errors.BagError` line instead of a hang or a traceback inside rosbags. Every
storage file that will be opened is a regular file (a FIFO or a device is refused unread).
"""

from __future__ import annotations

import os
from pathlib import Path
import stat
from typing import Any

from poem_ros.bags.files import kind_of, path_stat, read_regular, require_storage_file
from poem_ros.bags.writer import CONFIG_KEY
from poem_ros.bounded_yaml import load_yaml, MAX_BYTES
from poem_ros.errors import BagError, ConfigError

__all__ = ['resolve_bag', 'bag_custom_data', 'bag_config_text']

_STORAGE_SUFFIXES = {'.mcap': 'mcap', '.db3': 'sqlite3'}


def _storage_files(path: Path) -> list[Path]:
    """
    Storage files directly in a directory (by suffix, whatever they are), sorted by name.

    Whoever opens one checks that it is a regular file first.
    """
    try:
        return sorted(p for p in path.iterdir() if p.suffix in _STORAGE_SUFFIXES)
    except OSError as exc:
        raise BagError(f'cannot list bag {path}: {exc.strerror or exc}') from None


def _shape(value: Any) -> str:
    """Say what a metadata value is without printing it (it may be large)."""
    if isinstance(value, (dict, list)):
        inner = value.values() if isinstance(value, dict) else value
        held = ', '.join(sorted({type(v).__name__ for v in inner})) or 'nothing'
        return f'a {"mapping" if isinstance(value, dict) else "list"} of {held}'
    name = type(value).__name__
    return f'{"an" if name[0] in "aeiou" else "a"} {name}'


def _text(info: dict[str, Any], key: str, path: Path) -> str | None:
    """Return a metadata entry that must be a string (or absent)."""
    value = info.get(key)
    if value is None or isinstance(value, str):
        return value
    raise BagError(f'bag {path}: metadata.yaml {key} must be a string, not {_shape(value)}')


def _custom_data(info: dict[str, Any], path: Path) -> dict[str, str]:
    """Return ``custom_data``: a mapping of strings (numbers and booleans kept as text)."""
    custom = info.get('custom_data') or {}
    plain = (str, int, float, bool)
    if not isinstance(custom, dict) or not all(
        isinstance(k, plain) and isinstance(v, plain) for k, v in custom.items()
    ):
        raise BagError(f'bag {path}: metadata.yaml custom_data must be a mapping of strings to '
                       f'strings, not {_shape(custom)}')
    return {str(k): str(v) for k, v in custom.items()}


def _listed(info: dict[str, Any], path: Path) -> list[str]:
    """Return ``relative_file_paths``: a list of file names."""
    files = info.get('relative_file_paths') or []
    if not isinstance(files, list) or not all(isinstance(f, str) for f in files):
        raise BagError(f'bag {path}: metadata.yaml relative_file_paths must be a list of file '
                       f'names, not {_shape(files)}')
    return files


def _count(value: Any) -> bool:
    """Whether a metadata value is a count or a time in nanoseconds (an int, not a bool)."""
    return isinstance(value, int) and not isinstance(value, bool) and value >= 0


def _check_topics(info: dict[str, Any], path: Path) -> None:
    """
    Refuse the fields rosbags builds its connections from unless they have their types.

    ``topics_with_message_count`` (names, types, formats as strings, counts as integers),
    ``duration``, ``starting_time`` and ``message_count``: rosbags indexes and adds them as given.
    """
    topics = info.get('topics_with_message_count', [])
    where = f'bag {path}: metadata.yaml'
    if not isinstance(topics, list):
        raise BagError(f'{where} topics_with_message_count must be a list, not {_shape(topics)}')
    for i, entry in enumerate(topics):
        meta = entry.get('topic_metadata') if isinstance(entry, dict) else None
        ok = (isinstance(meta, dict) and _count(entry.get('message_count'))
              and all(isinstance(meta.get(k), str)
                      for k in ('name', 'type', 'serialization_format'))
              and meta['name'].startswith('/') and '/' in meta['type']
              and isinstance(meta.get('offered_qos_profiles', ''), (str, list))
              and isinstance(meta.get('type_description_hash', ''), str))
        if not ok:
            raise BagError(f'{where} topics_with_message_count[{i}] must hold topic_metadata'
                           ' (an absolute topic name, a pkg/msg/Type type and a'
                           ' serialization_format) and an integer message_count')
    for key, inner in (('duration', 'nanoseconds'), ('starting_time', 'nanoseconds_since_epoch')):
        value = info.get(key, {inner: 0})
        if not isinstance(value, dict) or not _count(value.get(inner)):
            raise BagError(f'{where} {key} must be a mapping with an integer {inner}')
    if not _count(info.get('message_count', 0)) or not _count(info.get('version', 0)):
        raise BagError(f'{where} version and message_count must be non-negative integers')


def _metadata(path: Path) -> dict[str, Any]:
    """
    Return the ``rosbag2_bagfile_information`` of a bag directory's metadata.yaml.

    Read with the bounded YAML loader (a hostile bag cannot make it hang or recurse) from a
    regular file only.
    """
    meta = path / 'metadata.yaml'
    try:
        doc = load_yaml(read_regular(meta, MAX_BYTES), str(meta))
    except ConfigError as exc:
        raise BagError(f'bag {path}: unreadable metadata.yaml ({exc})') from None
    info = doc.get('rosbag2_bagfile_information') if isinstance(doc, dict) else None
    if not isinstance(info, dict):
        raise BagError(f'bag {path}: metadata.yaml holds no rosbag2_bagfile_information mapping')
    return info


def resolve_bag(path: str | Path) -> tuple[list[Path], str, str | None, dict[str, str], list[str]]:
    """
    Return what AnyReader should open for a bag path, and what it found.

    The storage, the compression, custom_data and a problem line for each storage file its
    metadata.yaml does not list (which is not read). Every file that will be opened is a regular
    file (a FIFO or device is refused before anything reads it).
    """
    p = Path(path)
    mode = path_stat(p).st_mode
    if stat.S_ISREG(mode) and p.name == 'metadata.yaml':
        p = p.parent
        mode = path_stat(p).st_mode
    if stat.S_ISREG(mode):
        if p.suffix not in _STORAGE_SUFFIXES:
            raise BagError(f'{p} is not a bag: expected a rosbag2 directory or a .mcap/.db3 file')
        require_storage_file(p)
        return [p], _STORAGE_SUFFIXES[p.suffix], None, {}, []
    if not stat.S_ISDIR(mode):
        raise BagError(f'{p} is {kind_of(mode)}, not a bag: expected a rosbag2 directory or a '
                       '.mcap/.db3 file (bags are read from regular files only)')
    if os.path.lexists(p / 'metadata.yaml'):
        info = _metadata(p)
        _check_topics(info, p)
        custom = _custom_data(info, p)
        storage = _text(info, 'storage_identifier', p) or 'unknown'
        compression = (_text(info, 'compression_mode', p) or '').lower() or None
        listed = {Path(f).name for f in _listed(info, p)}
        for name in sorted(listed):
            require_storage_file(p / name, 'file listed in metadata.yaml')
        unlisted = [
            f'{f.name} is not listed in metadata.yaml and was not read'
            for f in _storage_files(p)
            if f.name not in listed and f.with_suffix('').name not in listed
        ]
        return [p], storage, compression, custom, unlisted
    files = _storage_files(p)
    if not files:
        raise BagError(f'{p} is not a bag: no metadata.yaml and no .mcap or .db3 file in it')
    for f in files:
        require_storage_file(f)
    kinds = {_STORAGE_SUFFIXES[f.suffix] for f in files}
    if len(kinds) > 1:
        raise BagError(
            f'{p} has no metadata.yaml and mixes .mcap and .db3 files; open one of them'
        )
    return files, kinds.pop(), None, {}, []


def bag_custom_data(path: str | Path) -> dict[str, str]:
    """
    Return the bag's custom_data (e.g. ``poem_ros.config``, the config that wrote it).

    {} if none.
    """
    return resolve_bag(path)[3]


def bag_config_text(custom: dict[str, str], path: str | Path) -> str | None:
    """
    Return the config a bag stores (custom_data ``poem_ros.config``), or None.

    Checked with the bounded YAML loader first, so a hostile stored config (a "billion laughs",
    a self-referencing anchor, 5000 nested brackets) is one BagError line, not a hang.
    """
    text = custom.get(CONFIG_KEY)
    if not text:
        return None
    try:
        load_yaml(text, f'bag {path}: its stored config (custom_data {CONFIG_KEY})')
    except ConfigError as exc:
        raise BagError(f'{exc}; give --config FILE to read the bag with another config') from None
    return text
