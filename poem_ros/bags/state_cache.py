"""
A bag's state log (what `poem deploy-check` reads of it) kept once read, as its transitions are.

:func:`~poem_ros.bags.reader.read_state_log` with a cache folder keeps the robot's states as
they were sent (stamps, bag times, states, efforts, why a message could not be mapped), the
commands it logged, the joint-name lists and the reader's notes in one Arrow IPC file under the
folder, keyed as the transitions' cache is (:func:`~poem_ros.bags.cache.cache_key`, kind
``state_log``): the SHA-256 of the bag's files, the reading settings and the version. The file is
one row whose cells are the whole arrays; it is used only when it is a regular file within
:func:`~poem_ros.bags.cache.size_limit`, its key is the bag's now, its arrays have the types and
lengths the bag's settings make and their SHA-256 is the one it was written with; anything else is
refused in one warning line and the bag read again.
"""

from __future__ import annotations

from collections.abc import Callable
import hashlib
import json
import logging
import os
from pathlib import Path
from typing import Any, Protocol, TYPE_CHECKING, TypeVar

import numpy as np
from poem_ros.atomic import atomic_path
from poem_ros.bags.cache import (arrow, cache_file, cache_key, cache_state, column_values,
                                 one_chunk, read_file_table, refused_unless_sound)
from poem_ros.bags.layout import state_spec
from poem_ros.bags.streams import (as_lengths, DEFECT, defect_codes, Defects, MAX_DEFECTS, Rows,
                                   StateStream, Stream)
from poem_ros.errors import BagError

if TYPE_CHECKING:
    from poem_ros.bags.sections import ReadsBagSections

__all__ = ['KIND', 'cached_state_log', 'load_state_log', 'save_state_log', 'state_log_cache']

log = logging.getLogger(__name__)
KIND = 'state_log'
_META = b'poem_ros.state_log'


class StateLog(Protocol):
    """What is kept of :class:`poem_ros.bags.reader.StateLog` (its path is the bag's)."""

    @property
    def states(self) -> StateStream:
        """Return the joint_states as read."""

    @property
    def commands(self) -> Stream | None:
        """Return the commands logged, if any."""

    @property
    def name_orders(self) -> dict[tuple[str, ...], int]:
        """Return the joint-name lists of the state messages, counted in message order."""

    @property
    def notes(self) -> list[str]:
        """Return what the reader noted."""


Log = TypeVar('Log', bound=StateLog)
_ARRAYS = (  # name, dtype, the width of a row (0: one number a row; names of widths below)
    ('stamps', np.int64, 0), ('times', np.int64, 0), ('states', np.float64, 'state'),
    ('efforts', np.float64, 'action'), ('effort_lengths', np.int64, 0),
    ('defect_codes', np.int64, 0), ('command_times', np.int64, 0),
    ('command_values', np.float64, 'action'), ('command_lengths', np.int64, 0),
)


def _digest(arrays: dict[str, np.ndarray], meta: str) -> str:
    """Return the SHA-256 of the arrays and the metadata they were written with."""
    h = hashlib.sha256(meta.encode())
    for name, dtype, _ in _ARRAYS:
        h.update(np.ascontiguousarray(arrays[name], dtype).reshape(-1).view(np.uint8))  # no copy
    return h.hexdigest()


def _arrays(states: StateStream, commands: Stream | None
            ) -> tuple[dict[str, np.ndarray], list[str]]:
    """Return a state log's arrays, its defects as codes and the texts they stand for."""
    codes, seen = defect_codes(states.defects, len(states.times))
    texts = sorted(set(seen[1:]))
    lut = np.array([0] + [texts.index(t) + 1 for t in seen[1:]], np.int64)
    efforts, cmd = states.efforts, commands.values if commands is not None else None
    assert isinstance(efforts, Rows) and (cmd is None or isinstance(cmd, Rows))
    width = efforts.values.shape[1]
    return {
        'stamps': states.stamps, 'times': states.times, 'states': states.states,
        'efforts': efforts.values, 'effort_lengths': efforts.lengths,
        'defect_codes': lut[codes],
        'command_times': (commands.times if commands is not None else np.zeros(0, np.int64)),
        'command_values': cmd.values if cmd is not None else np.zeros((0, width)),
        'command_lengths': cmd.lengths if cmd is not None else np.zeros(0, np.int64),
    }, texts


def save_state_log(file: Path, key: dict[str, Any], log_: StateLog) -> None:
    """Write a state log under ``key`` (atomically)."""
    pa = arrow()
    arrays, texts = _arrays(log_.states, log_.commands)
    meta = json.dumps({'key': key, 'defects': texts, 'notes': log_.notes,
                       'commands': log_.commands is not None,
                       'name_orders': [[list(k), v] for k, v in log_.name_orders.items()]},
                      sort_keys=True)
    columns = [pa.LargeListArray.from_arrays(
        pa.array([0, arrays[name].size], pa.int64()),
        pa.array(np.ascontiguousarray(arrays[name], dtype).reshape(-1)))
        for name, dtype, _ in _ARRAYS]
    table = pa.table(columns, names=[a[0] for a in _ARRAYS]).replace_schema_metadata(
        {_META: meta, b'poem_ros.data_sha256': _digest(arrays, meta)})
    file.parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(file) as tmp, pa.OSFile(str(tmp), 'wb') as sink:
        with pa.ipc.new_file(sink, table.schema) as writer:
            writer.write_table(table)


def _checked_meta(meta: dict[str, Any], key: dict[str, Any], file: Path, path: str | Path
                  ) -> None:
    """Refuse metadata made under another key or not of the shape :func:`save_state_log` writes."""
    if meta.get('key') != key:
        raise BagError(f'cache {file} was made from other bag contents or settings than '
                       f'{path} has now; not used')
    lists = [meta.get(k) for k in ('defects', 'notes', 'name_orders')]
    if not all(isinstance(x, list) for x in lists) or len(lists[0]) > MAX_DEFECTS:
        raise BagError(f'cache {file} does not hold the state log of {path}; not used')
    strings = all(isinstance(t, str) for t in lists[0] + lists[1])
    orders = all(isinstance(o, list) and len(o) == 2 and isinstance(o[0], list)
                 and all(isinstance(n, str) for n in o[0]) and type(o[1]) is int and o[1] >= 0
                 for o in lists[2])
    if not (strings and orders and isinstance(meta.get('commands'), bool)):
        raise BagError(f'cache {file} does not hold the state log of {path}; not used')


def load_state_log(file: Path, key: dict[str, Any], path: str | Path, cfg: ReadsBagSections
                   ) -> tuple[StateStream, Stream | None, dict[tuple[str, ...], int], list[str]]:
    """
    Return the states, commands, name lists and notes a cache file holds for a bag.

    :raises BagError: one line, when the file is not a regular file, is too large, was made under
        another key or does not hold the arrays the bag's state log would have.
    """
    spec = state_spec(cfg)
    with refused_unless_sound(file):
        table, whole = read_file_table(file, path)
        raw = (table.schema.metadata or {}).get(_META, b'{}').decode()
        meta = json.loads(raw)
        if not isinstance(meta, dict):
            raise BagError(f'cache {file} does not hold the state log of {path}; not used')
        _checked_meta(meta, key, file, path)
        arrays = _columns(table, whole, file, path, spec.state_dim, spec.action_dim,
                          len(meta['defects']))
        if (table.schema.metadata or {}).get(b'poem_ros.data_sha256', b'').decode() != _digest(
                arrays, raw):
            raise BagError(f'cache {file} holds other numbers than it was written with; not used')
    codes = arrays['defect_codes']
    states = StateStream(stamps=arrays['stamps'], times=arrays['times'], states=arrays['states'],
                         efforts=Rows(arrays['efforts'], as_lengths(arrays['effort_lengths'])),
                         defects=Defects(codes.astype(DEFECT), ('', *meta['defects'])))
    commands = Stream(arrays['command_times'], Rows(arrays['command_values'],
                                                    as_lengths(arrays['command_lengths'])))
    orders = {tuple(names): count for names, count in meta['name_orders']}
    return states, commands if meta['commands'] else None, orders, meta['notes']


def _columns(table: Any, whole: np.ndarray, file: Path, path: str | Path, ds: int, da: int,
             texts: int) -> dict[str, np.ndarray]:
    """Return the arrays of a one-row table, checked for their types, lengths and codes."""
    pa = arrow()
    wrong = BagError(f'cache {file} does not hold the state log of {path}; not used')
    want = pa.schema([(name, pa.large_list(pa.from_numpy_dtype(dtype)))
                      for name, dtype, _ in _ARRAYS])
    if not table.schema.equals(want, check_metadata=False) or table.num_rows != 1:
        raise wrong
    table.validate(full=True)
    widths = {0: 1, 'state': ds, 'action': da}
    out = {}
    for name, _, width in _ARRAYS:
        col = one_chunk(table.column(name))
        flat = col.flatten()
        if col.null_count or flat.null_count or len(flat) % widths[width]:
            raise wrong
        values = column_values(flat, whole, file)  # a writable view of the file's bytes
        out[name] = values.reshape(-1, widths[width]) if width else values
    n, m = len(out['times']), len(out['command_times'])
    if (any(len(out[c]) != n for c in ('stamps', 'states', 'efforts', 'effort_lengths',
                                       'defect_codes'))
            or any(len(out[c]) != m for c in ('command_values', 'command_lengths'))
            or (n and not 0 <= out['defect_codes'].min() <= out['defect_codes'].max() <= texts)):
        raise wrong
    return out


def state_log_cache(path: str | Path, cfg: ReadsBagSections, folder: Path) -> dict[str, str]:
    """Return a bag's state-log cache file under ``folder`` and whether deploy-check uses it."""
    key = cache_key(path, cfg, KIND)
    file = cache_file(path, folder, key)
    return cache_state(file, lambda: load_state_log(file, key, path, cfg))


def cached_state_log(path: str | Path, cfg: ReadsBagSections, folder: Path,
                     read: Callable[[str | Path, ReadsBagSections], Log],
                     make: Callable[..., Log]) -> Log:
    """Return a bag's state log from its cache when that is current, else ``read`` and keep it."""
    key = cache_key(path, cfg, KIND)
    file = cache_file(path, folder, key)
    if os.path.lexists(file):
        try:
            states, commands, orders, notes = load_state_log(file, key, path, cfg)
            return make(Path(path), states, commands, orders, notes)
        except BagError as exc:
            log.warning('%s', exc)
    found = read(path, cfg)
    try:
        save_state_log(file, key, found)
    except OSError as exc:
        log.warning('cache %s not written: %s', file, exc.strerror or exc)
    return found
