"""
A bag's aligned transitions kept once read: an Arrow IPC file under a cache folder.

One file per bag path and settings (``<folder>/<digest of both>.arrow``) holds the transitions
:func:`~poem_ros.bags.reader.read_bag` made of the bag and the problems it found, and the key they
were made under: the SHA-256 of every file the bag is read from (metadata.yaml and the storage
files), the settings that change what is read or how it is aligned (the ``system``, ``topics``,
``data``, ``sim`` and ``initial_state`` sections) and :data:`CACHE_VERSION`. A cache file is
input like any other: it is used only when it is a regular file no larger than
:func:`size_limit` whose key is exactly the one of the bag as it is now and whose columns have
the expected types and widths (the transitions are checked as any are); anything else is refused
in one line and the bag read again.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import asdict
import hashlib
import json
import os
from pathlib import Path
import stat
from typing import Any, TYPE_CHECKING

import numpy as np
from poem_ros.atomic import atomic_path
from poem_ros.bags.files import require_regular, SQLITE_SIDECARS
from poem_ros.bags.layout import state_spec
from poem_ros.bags.metadata import resolve_bag
from poem_ros.core.dataset import COLUMNS, Transitions
from poem_ros.errors import BagError, DataError

if TYPE_CHECKING:
    from poem_ros.bags.sections import ReadsBagSections
    import pyarrow as pa

__all__ = ['CACHE_VERSION', 'KEY_SECTIONS', 'arrow', 'cache_file', 'cache_key', 'cache_state',
           'column_values', 'default_cache_dir', 'load_cached', 'one_chunk', 'read_file_table',
           'refused_unless_sound', 'save_cached', 'size_limit']

CACHE_VERSION = 2
"""Bumped whenever what the reader makes of a bag changes (2: the key names what is kept)."""
KEY_SECTIONS = ('system', 'topics', 'data', 'sim', 'initial_state')
"""The config sections reading and alignment depend on (a change in any other keeps the cache)."""
_KEY = b'poem_ros.cache_key'
_PROBLEMS = b'poem_ros.problems'
_DIGEST = b'poem_ros.data_sha256'
_BLOCK = 1 << 20


def arrow() -> Any:
    """Return pyarrow, imported when a cache is read or written."""
    # pyarrow: 28 MB resident once imported, so only the commands that use a cache pay for it
    import pyarrow
    return pyarrow


def default_cache_dir() -> Path:
    """Return ``$POEM_CACHE``, else ``$XDG_CACHE_HOME/poem_ros/bags``, else ``~/.cache/...``."""
    if os.environ.get('POEM_CACHE'):
        return Path(os.environ['POEM_CACHE'])
    base = os.environ.get('XDG_CACHE_HOME') or str(Path.home() / '.cache')
    return Path(base) / 'poem_ros' / 'bags'


def _bag_files(path: str | Path) -> list[Path]:
    """
    Return every file a bag may be read from.

    Its storage files, metadata.yaml and sqlite's sidecars: of a directory, every such file in it.
    """
    opened = resolve_bag(path)[0]  # refuses what is no bag, or not regular files
    names = [p for o in opened for p in (o.iterdir() if o.is_dir() else [o])]
    storage = {p for p in names if p.suffix in ('.mcap', '.db3') or p.name == 'metadata.yaml'}
    sides = {Path(f'{p}{s}') for p in storage for s in SQLITE_SIDECARS}
    return sorted(storage | {p for p in sides if os.path.lexists(p)})


def _digest(path: Path) -> str:
    """Return the SHA-256 of a regular file's bytes, read a block at a time."""
    require_regular(path)
    h = hashlib.sha256()
    with open(path, 'rb') as fh:
        while block := fh.read(_BLOCK):
            h.update(block)
    return h.hexdigest()


def cache_key(path: str | Path, cfg: ReadsBagSections,
              kind: str = 'transitions') -> dict[str, Any]:
    """
    Return the key of what is kept of a bag: its files' hashes, the settings, the version.

    ``kind``: what is kept, ``transitions`` (a fit's) or ``state_log`` (deploy-check's).
    """
    settings = json.dumps({s: asdict(getattr(cfg, s)) for s in KEY_SECTIONS}, sort_keys=True,
                          default=str)
    return {
        'version': CACHE_VERSION,
        'kind': kind,
        'files': {p.name: _digest(p) for p in _bag_files(path)},
        'settings': hashlib.sha256(settings.encode()).hexdigest(),
    }


def cache_file(path: str | Path, folder: Path, key: dict[str, Any]) -> Path:
    """
    Return the cache file of a bag path read under a key's settings, under ``folder``.

    One file a bag and settings (trials of other settings keep theirs); the bag's contents are
    not in the name: a bag that changed finds its old cache, and refuses it.
    """
    where = f"{Path(path).resolve()}\n{key['settings']}\n{key['kind']}"
    return folder / f'{hashlib.sha256(where.encode()).hexdigest()[:32]}.arrow'


def size_limit(path: str | Path) -> int:
    """Return the most bytes a bag's cache may hold: 8 times its files, and 1 MiB."""
    return 8 * sum(p.stat().st_size for p in _bag_files(path)) + (1 << 20)


def _schema(ds: int, da: int, key: dict[str, Any], problems: list[str], digest: str = ''
            ) -> pa.Schema:
    """Return the columns of a cache of ``ds``-wide states and ``da``-wide actions."""
    pa = arrow()
    return pa.schema([
        ('states', pa.list_(pa.float64(), ds)), ('actions', pa.list_(pa.float64(), da)),
        ('rewards', pa.float64()), ('next_states', pa.list_(pa.float64(), ds)),
        ('terminated', pa.bool_()), ('truncated', pa.bool_()), ('episodes', pa.int64()),
    ], metadata={_KEY: json.dumps(key, sort_keys=True), _PROBLEMS: json.dumps(problems),
                 _DIGEST: digest})


def _data_digest(data: Transitions) -> str:
    """Return the SHA-256 of the transitions' arrays (what a flipped bit in the file changes)."""
    h = hashlib.sha256()
    for name in COLUMNS:
        h.update(np.ascontiguousarray(getattr(data, name)).reshape(-1).view(np.uint8))  # no copy
    return h.hexdigest()


def save_cached(file: Path, key: dict[str, Any], data: Transitions, problems: list[str]) -> None:
    """Write transitions and their problems under ``key`` (atomically)."""
    pa = arrow()
    ds, da = data.states.shape[1], data.actions.shape[1]
    schema = _schema(ds, da, key, problems, _data_digest(data))

    def wide(a: np.ndarray, width: int) -> pa.Array:
        return pa.FixedSizeListArray.from_arrays(pa.array(a.reshape(-1)), width)
    table = pa.table([wide(data.states, ds), wide(data.actions, da), pa.array(data.rewards),
                      wide(data.next_states, ds), pa.array(data.terminated),
                      pa.array(data.truncated), pa.array(data.episodes)], schema=schema)
    file.parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(file) as tmp, pa.OSFile(str(tmp), 'wb') as sink:
        with pa.ipc.new_file(sink, schema) as writer:
            writer.write_table(table)


def load_cached(file: Path, key: dict[str, Any], path: str | Path, cfg: ReadsBagSections
                ) -> tuple[Transitions, list[str]]:
    """
    Return the transitions and problems a cache file holds for a bag read under ``key``.

    :raises BagError: one line, when the file is not a regular file, is too large, was made under
        another key or does not hold the columns the bag's transitions would have.
    """
    spec, pa = state_spec(cfg), arrow()
    with refused_unless_sound(file):
        table, whole = read_file_table(file, path)
        meta = table.schema.metadata or {}
        if json.loads(meta.get(_KEY, b'null')) != key:
            raise BagError(f'cache {file} was made from other bag contents or settings than '
                           f'{path} has now; not used')
        problems = json.loads(meta[_PROBLEMS])
        want = _schema(spec.state_dim, spec.action_dim, key, [])
        if (not table.schema.equals(want, check_metadata=False) or not isinstance(problems, list)
                or not all(isinstance(p, str) for p in problems)):
            raise BagError(f'cache {file} does not hold the columns of {path}; not used')
        table.validate(full=True)
        cols = {name: one_chunk(table.column(name)) for name in table.column_names}
        if any(c.null_count or (pa.types.is_fixed_size_list(c.type) and c.flatten().null_count)
               for c in cols.values()):
            raise BagError(f'cache {file} has empty cells; not used')
        flat = {name: column_values(col.flatten() if pa.types.is_fixed_size_list(col.type)
                                    else col, whole, file) for name, col in cols.items()}
        n = table.num_rows
        data = Transitions(
            states=flat['states'].reshape(n, spec.state_dim),
            actions=flat['actions'].reshape(n, spec.action_dim), rewards=flat['rewards'],
            next_states=flat['next_states'].reshape(n, spec.state_dim),
            terminated=flat['terminated'], truncated=flat['truncated'],
            episodes=flat['episodes'])
        if meta.get(_DIGEST, b'').decode() != _data_digest(data):
            raise BagError(f'cache {file} holds other numbers than it was written with; not used')
    return data, problems  # writable views of the file's bytes, read once: no copy of them


def one_chunk(column: pa.ChunkedArray) -> pa.Array:
    """Return a column as one array: its one chunk as it is (combine_chunks would copy it)."""
    return column.chunk(0) if column.num_chunks == 1 else column.combine_chunks()


def read_file_table(file: Path, path: str | Path) -> tuple[pa.Table, np.ndarray]:
    """
    Return the table of a cache file and the file's bytes it lies in (read once, writable).

    :raises BagError: one line, when the file is not a regular file within :func:`size_limit`.
    """
    require_regular(file, 'cache file')
    limit = size_limit(path)
    fd = os.open(file, os.O_RDONLY | getattr(os, 'O_NONBLOCK', 0))  # a FIFO put there: no wait
    with os.fdopen(fd, 'rb') as fh:
        st = os.fstat(fh.fileno())
        if not stat.S_ISREG(st.st_mode):
            raise BagError(f'cache {file} is not a regular file; not used')
        if st.st_size > limit:
            raise BagError(f'cache {file} holds {st.st_size} bytes, more than the {limit} its '
                           'bag could make; not used')
        whole = np.empty(st.st_size, np.uint8)
        if fh.readinto(memoryview(whole)) != st.st_size:
            raise BagError(f'cache {file} changed while it was read; not used')
    pa = arrow()
    return pa.ipc.open_file(pa.BufferReader(pa.py_buffer(whole))).read_all(), whole


def column_values(column: pa.Array, whole: np.ndarray, file: Path) -> np.ndarray:
    """
    Return a numeric column's values as a writable view of the file's bytes it lies in (no copy).

    Booleans (bits in Arrow) come unpacked, in a new array.

    :raises BagError: one line, when the values do not lie within those bytes as written.
    """
    if arrow().types.is_boolean(column.type):
        return column.to_numpy(zero_copy_only=False, writable=True)
    dtype = np.dtype(column.type.to_pandas_dtype())
    values = column.buffers()[1]
    if not len(column):  # an empty column need not point into the file
        return np.empty(0, dtype)
    if values is None:
        raise BagError(f'cache {file} does not hold its columns where it says; not used')
    start = values.address - whole.ctypes.data + column.offset * dtype.itemsize
    end = start + len(column) * dtype.itemsize
    if not 0 <= start <= end <= whole.size or start % dtype.itemsize:
        raise BagError(f'cache {file} does not hold its columns where it says; not used')
    return whole[start:end].view(dtype)


def cache_state(file: Path, check: Callable[[], object]) -> dict[str, str]:
    """Return a cache file and whether it would be used: ``current``, ``absent`` or why not."""
    if not os.path.lexists(file):
        return {'file': str(file), 'state': 'absent'}
    try:
        check()
    except BagError as exc:
        return {'file': str(file), 'state': str(exc)}
    return {'file': str(file), 'state': 'current'}


@contextmanager
def refused_unless_sound(file: Path) -> Iterator[None]:
    """Turn any failure of reading a cache file into one BagError line saying it is not used."""
    pa = arrow()
    try:
        yield
    except BagError:
        raise
    except (pa.ArrowException, DataError, ValueError, KeyError, TypeError, OSError,
            UnicodeDecodeError) as exc:
        raise BagError(f'cache {file} is unreadable ({type(exc).__name__}: '
                       f'{str(exc)[:200]}); not used') from None
