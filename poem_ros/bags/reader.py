"""
Read rosbag2 bags (mcap or sqlite3, zstd or not, ours or foreign) into Transitions.

A bag is a rosbag2 directory (metadata.yaml + storage files), a directory that lost its
metadata.yaml but holds .mcap/.db3 files, or a single .mcap/.db3 file. Messages are decoded with
the definitions embedded in the bag, or with the ROS 2 Jazzy types when it has none. Only regular
files are opened (a FIFO or a device is refused before anything reads it), and metadata.yaml and
the stored config are read with the bounded YAML loader: a hostile bag is one BagError line.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
import gc
import itertools
import logging
import operator
import os
from pathlib import Path
import struct
from typing import Any, TYPE_CHECKING

import numpy as np
from poem_ros.bags.align import align, episode_sync, StateStream, Stream
from poem_ros.bags.cache import cache_file, cache_key, cache_state, load_cached, save_cached
from poem_ros.bags.cdr_columns import same_definition, TopicDecoder
from poem_ros.bags.layout import (COMMAND_TYPE, EPISODE_TYPE, JOINT_STATE_TYPE, REWARD_TYPE,
                                  state_spec, StateSpec, topic_names, TopicNames, TRAJECTORY_TYPE,
                                  typestore)
from poem_ros.bags.metadata import bag_config_text, bag_custom_data, resolve_bag
from poem_ros.bags.state_cache import cached_state_log, state_log_cache
from poem_ros.bags.topic_streams import MAX_ORDERS, StateBuilder, StreamBuilder
from poem_ros.core.dataset import COLUMNS, Transitions
from poem_ros.errors import BagError
from rosbags.highlevel import AnyReader

if TYPE_CHECKING:
    from collections.abc import Sequence

    from poem_ros.bags.sections import ReadsBagSections
    from rosbags.interfaces import Connection

__all__ = ['MAX_ORDERS', 'read_bag', 'read_transitions', 'bag_info', 'bag_custom_data',
           'bag_config_text', 'read_state_log', 'StateLog']

log = logging.getLogger(__name__)
BATCH = 8192
"""Messages read and decoded together (one batch's columns are what reading holds extra)."""
_CONN_KEY = operator.attrgetter('id', 'owner')
"""A connection in a reader of several files (their ids start at 1 in each)."""


@dataclass
class _Contents:
    """What one pass over a bag found: metadata, topic summary and the layout topics' data."""

    path: Path
    storage: str
    compression: str | None
    custom_data: dict[str, str]
    topics: dict[str, dict[str, Any]]
    message_count: int
    duration_s: float
    states: StateStream | None = None
    streams: dict[str, Stream] = field(default_factory=dict)
    fatal: list[str] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)
    name_orders: dict[tuple[str, ...], int] = field(default_factory=dict)


def _topic_summary(reader: AnyReader) -> dict[str, dict[str, Any]]:
    """Topic -> {'type', 'count'}, JSON-able."""
    return {name: {'type': info.msgtype or 'mixed', 'count': int(info.msgcount)}
            for name, info in reader.topics.items()}


def _missing_topic(contents: _Contents, names: TopicNames) -> str:
    """One line saying the joint_states topic is absent, what there is, and how to map it."""
    found = ', '.join(f"{t} ({v['type']})" for t, v in contents.topics.items()) or 'none'
    js = [t for t, v in contents.topics.items() if v['type'] == JOINT_STATE_TYPE]
    hint = f'JointState topics in the bag: {", ".join(js)}; ' if js else ''
    return (
        f'bag {contents.path} has no topic {names.joint_states} ({JOINT_STATE_TYPE}); '
        f'expected {", ".join(names.types())}; found: {found}; {hint}map them in the config with '
        f"topics.joint_states (an absolute name like '/joint_states' is used as is) or "
        f"topics.namespace (now '{names.namespace}')"
    )


def _connections(
    reader: AnyReader, topic: str, msgtype: str, contents: _Contents
) -> list[Connection]:
    """
    Return the reader's connections of a layout topic; a wrong type is fatal for reading.

    Commands may also be a JointTrajectory.
    """
    allowed = {msgtype, TRAJECTORY_TYPE} if msgtype == COMMAND_TYPE else {msgtype}
    conns = [c for c in reader.connections if c.topic == topic]
    wrong = sorted({c.msgtype for c in conns if c.msgtype not in allowed})
    found = sorted({c.msgtype for c in conns})
    if wrong or len(found) > 1:
        contents.fatal.append(
            f'bag {contents.path}: topic {topic} has type {", ".join(found)}, '
            f'expected {" or ".join(sorted(allowed))}; point topics.* at a topic of that type'
        )
        return []
    return conns


Progress = Callable[[Path, int, int], None]
"""Told (bag, messages read, messages to read) while a bag is read: every few thousand messages and
at its end."""


class _Count:
    """Messages read of one bag, passed on to a :data:`Progress` every ``every`` messages."""

    def __init__(
        self, path: Path, total: int, progress: Progress | None, every: int = 8192
    ) -> None:
        """Nothing read yet."""
        self.path, self.total, self.progress, self.every, self.done = (
            path,
            total,
            progress,
            every,
            0,
        )

    def add(self, n: int) -> None:
        """``n`` more messages (told on when a multiple of ``every`` was passed)."""
        before, self.done = self.done, self.done + n
        if self.progress is not None and self.done // self.every > before // self.every:
            self.progress(self.path, self.done, self.total)

    def end(self) -> None:
        """Note that the bag is read."""
        if self.progress is not None:
            self.progress(self.path, self.total, self.total)


class _Topic:
    """A layout topic being read: its connections, decoder and builder, and what failed."""

    def __init__(self, reader: AnyReader, conns: list[Connection],
                 builder: Callable[[list[tuple[str, ...]]], StateBuilder | StreamBuilder]
                 ) -> None:
        """Decode in bulk where the bag defines the type as ROS 2 Jazzy does."""
        msgtype = conns[0].msgtype
        self.conns = conns
        self.decoder = TopicDecoder(msgtype, lambda raw: reader.deserialize(raw, msgtype),
                                    same_definition(reader.typestore, typestore(), msgtype))
        self.builder = builder(self.decoder.name_lists)
        self.error: Exception | None = None


def _take(chunk: list[tuple[Connection, int, bytes]], topics: list[_Topic],
          topic_of: dict[tuple[int, object], int], count: _Count) -> None:
    """
    Decode a chunk of messages of every topic into its builder, one batch per topic.

    The first failure of a topic is kept, and the topic read no further (:func:`_read_topics`).
    """
    if not chunk:
        return
    conns, times, raws = zip(*chunk)
    count.add(len(chunk))
    which = np.fromiter(map(topic_of.__getitem__, map(_CONN_KEY, conns)), np.int64,
                        count=len(chunk))
    stamps = np.fromiter(times, np.int64, count=len(chunk))
    for k, topic in enumerate(topics):
        rows = np.flatnonzero(which == k)
        if topic.error is not None or not rows.size:
            continue
        part = (raws if rows.size == len(raws) else
                operator.itemgetter(*rows.tolist())(raws) if rows.size > 1 else [raws[rows[0]]])
        try:
            topic.builder.add(topic.decoder.decode(part, stamps[rows]))
        except Exception as exc:
            topic.error = exc


def _read_topics(reader: AnyReader, topics: list[_Topic], count: _Count) -> None:
    """
    Read the layout topics in one pass over the bag, :data:`BATCH` messages at a time.

    What is raised is what reading the topics one after another raised: the first message of
    the first topic (in layout order) that fails to decode, unless the bag itself breaks before.
    """
    topic_of = {_CONN_KEY(c): k for k, t in enumerate(topics) for c in t.conns}
    if not topic_of:  # no connections at all would mean every message to rosbags
        return
    collecting = gc.isenabled()
    gc.disable()  # rosbags makes objects per message: full collections of a big process cost 2x
    try:
        _read_all(reader.messages(connections=[c for t in topics for c in t.conns]), topics,
                  topic_of, count)
    finally:
        if collecting:
            gc.enable()


def _read_all(messages: Iterator[tuple[Connection, int, bytes]], topics: list[_Topic],
              topic_of: dict[tuple[int, object], int], count: _Count) -> None:
    """Take the messages a chunk at a time; raise as :func:`_read_topics` says."""
    while True:
        chunk: list[tuple[Connection, int, bytes]] = []
        try:
            chunk.extend(itertools.islice(messages, BATCH))
        except Exception:
            _take(chunk, topics, topic_of, count)
            _raise_first(topics)
            raise
        if not chunk:
            break
        _take(chunk, topics, topic_of, count)
    _raise_first(topics)


def _bag_bytes(path: Path) -> int:
    """Return the bytes of a bag's regular files (a directory's, or the one file's)."""
    files = list(path.iterdir()) if path.is_dir() else [path]
    return sum(f.stat().st_size for f in files if f.is_file())


def _raise_first(topics: list[_Topic]) -> None:
    """Raise the failure of the first topic that failed."""
    for topic in topics:
        if topic.error is not None:
            raise topic.error


def _read_open(reader: AnyReader, path: Path, spec: StateSpec, names: TopicNames, max_age_ns: int,
               progress: Progress | None = None) -> _Contents:
    """Summary and layout-topic data of an open reader; decoding failures mean a corrupt bag."""
    count = int(reader.message_count)
    duration = round(max(0, reader.end_time - reader.start_time) / 1e9, 6) if count else 0.0
    contents = _Contents(path=path, storage='', compression=None, custom_data={},
                         topics=_topic_summary(reader), message_count=count, duration_s=duration)
    if not count:
        contents.fatal.append(f'bag {path} is empty (no messages)')
        return contents
    if names.joint_states not in contents.topics:
        contents.fatal.append(_missing_topic(contents, names))
    wanted = {names.joint_states: JOINT_STATE_TYPE, names.reward: REWARD_TYPE,
              names.episode: EPISODE_TYPE, names.commands: COMMAND_TYPE}
    widths = {REWARD_TYPE: 1, EPISODE_TYPE: 2, COMMAND_TYPE: spec.action_dim}
    held: dict[str, int] = {}
    counter = _Count(
        path, sum(int(c.msgcount) for c in reader.connections if c.topic in wanted), progress
    )
    layout, refused = {}, {}
    for topic, msgtype in wanted.items():  # what is refused is said in this order, below
        before = len(contents.fatal)
        if conns := _connections(reader, topic, msgtype, contents):
            layout[topic] = conns
        refused[topic] = contents.fatal[before:]
        del contents.fatal[before:]
    room = _bag_bytes(path) // 8 + 1024  # rows a lying index count may make us allocate
    topics = {}
    for topic, conns in layout.items():
        msgtype = wanted[topic]
        trajectory = conns[0].msgtype == TRAJECTORY_TYPE
        held_by_index = min(sum(int(c.msgcount) for c in conns), room)  # the columns' first size
        topics[topic] = _Topic(reader, conns, (
            lambda lists, n=held_by_index: StateBuilder(
                spec, max_age_ns, lists, contents.name_orders, capacity=n)
        ) if msgtype == JOINT_STATE_TYPE else (
            lambda lists, w=widths[msgtype], tr=trajectory, n=held_by_index: StreamBuilder(
                w, spec, lists, tr, capacity=n)))
    try:
        _read_topics(reader, list(topics.values()), counter)
    except Exception as exc:
        raise BagError(
            f'bag {path} is corrupt or unreadable: {type(exc).__name__}: {exc}'
        ) from None
    for topic, msgtype in wanted.items():
        contents.fatal += refused[topic]
        if (reading := topics.get(topic)) is None:
            continue
        if isinstance(reading.builder, StateBuilder):
            contents.states, unmapped, why, (others, named) = reading.builder.result()
            held[topic] = len(contents.states.times) + others
            if others and len(contents.states.times):
                contents.notes.append(
                    f'{others} x joint_states message(s) naming none of the joints '
                    f"{list(spec.joints)}, only {named} (another driver's; ignored)"
                )
            elif others:
                contents.fatal.append(
                    f'bag {path}: no joint_states message names any of the joints '
                    f'{list(spec.joints)}, they name {named} (map them with topics.joints; '
                    'robot: system.joints)'
                )
            elif unmapped and unmapped == len(contents.states.times):
                contents.fatal.append(f'bag {path}: {why}')
        else:
            contents.streams[msgtype] = reading.builder.result()
            held[topic] = len(contents.streams[msgtype].times)
    counter.end()
    for topic, n in held.items():
        said = contents.topics.get(topic, {}).get('count')
        if said is not None and said != n:
            contents.notes.append(
                f'metadata counts {said} message(s) on {topic}, the bag holds {n} '
                '(the count shown is what the bag holds)'
            )
            contents.topics[topic] = {**contents.topics[topic], 'count': n}
    if REWARD_TYPE in contents.streams and not len(contents.streams[REWARD_TYPE].times):
        del contents.streams[REWARD_TYPE]
        contents.notes.append(
            f'reward topic {names.reward} holds no messages: rewards computed by '
            'topics.reward_function instead'
        )
    elif REWARD_TYPE not in contents.streams and contents.states is not None:
        contents.notes.append(
            f'no reward topic {names.reward}: rewards computed by topics.reward_function'
        )
    return contents


def _load(path: str | Path, cfg: ReadsBagSections, progress: Progress | None = None) -> _Contents:
    """Open a bag once and pull out its summary and the layout topics."""
    paths, storage, compression, custom, unlisted = resolve_bag(path)
    spec, names = state_spec(cfg), topic_names(cfg)
    try:
        reader = AnyReader(paths, default_typestore=typestore())
        reader.open()
    except Exception as exc:
        raise BagError(f'cannot open bag {path} (corrupt, truncated or not rosbag2?): '
                       f'{type(exc).__name__}: {exc}') from None
    try:
        contents = _read_open(
            reader, Path(path), spec, names, int(cfg.topics.joint_max_age * 1e9), progress
        )
    except (TypeError, ValueError, KeyError, AttributeError, IndexError, struct.error) as exc:
        raise BagError(f'cannot read bag {path} (rosbags fails on what it holds, corrupt or'
                       f' hostile): {type(exc).__name__}: {str(exc)[:200]}') from None
    finally:
        reader.close()
    contents.storage, contents.compression, contents.custom_data = storage, compression, custom
    contents.notes += unlisted
    return contents


def _align(contents: _Contents, cfg: ReadsBagSections, hand_over: bool = False
           ) -> tuple[Transitions, list[str]]:
    """Run the alignment on loaded contents; ``hand_over``: its streams, freed once used."""
    assert contents.states is not None
    s = contents.streams
    take = s.pop if hand_over else s.get
    tr, problems = align(
        _hand_over_states(contents) if hand_over else contents.states,
        cfg,
        rewards=take(REWARD_TYPE, None),
        events=take(EPISODE_TYPE, None),
        commands=take(COMMAND_TYPE, None),
    )
    return tr, contents.notes + problems


def _hand_over_states(contents: _Contents) -> StateStream:
    """Return the contents' state stream and forget it, so the callee holds the only reference."""
    states, contents.states = contents.states, None
    assert states is not None
    return states


def read_bag(
    path: str | Path, cfg: ReadsBagSections, progress: Progress | None = None,
    cache: Path | None = None
) -> tuple[Transitions, list[str]]:
    """
    Transitions of one bag and the problems met (dropped data, each kind counted once).

    ``cache``: a folder where the transitions are kept once read (:mod:`poem_ros.bags.cache`)
    and taken from while the bag's files and the reading settings are the same; a cache file that
    is not is refused in one warning and the bag read again.

    :raises BagError: missing path, not a bag, corrupt, empty, no joint_states topic, wrong joints.
    """
    if cache is not None:
        return _read_cached(path, cfg, progress, cache)
    contents = _load(path, cfg, progress)
    if contents.fatal:
        raise BagError(contents.fatal[0])
    return _align(contents, cfg, hand_over=True)


def _read_cached(path: str | Path, cfg: ReadsBagSections, progress: Progress | None, folder: Path
                 ) -> tuple[Transitions, list[str]]:
    """Return a bag's transitions from its cache when that is current, else read and keep them."""
    key = cache_key(path, cfg)
    file = cache_file(path, folder, key)
    if os.path.lexists(file):
        try:
            return load_cached(file, key, path, cfg)
        except BagError as exc:
            log.warning('%s', exc)
    data, problems = read_bag(path, cfg, progress)
    try:
        save_cached(file, key, data, problems)
    except OSError as exc:
        log.warning('cache %s not written: %s', file, exc.strerror or exc)
    return data, problems


def read_transitions(paths: Sequence[str | Path] | str | Path, cfg: ReadsBagSections,
                     progress: Progress | None = None, cache: Path | None = None) -> Transitions:
    """
    Transitions of one or more bags, concatenated with episodes renumbered 0..E-1.

    Problems in the data are logged as warnings once the bags are read; a set of bags that yields
    no transition at all raises instead, its error naming them.

    ``cache``: as :func:`read_bag`.

    :raises BagError: as :func:`read_bag`, or when no transition could be extracted.
    """
    if isinstance(paths, (str, Path)):
        paths = [paths]
    if not paths:
        raise BagError('no bag paths given')
    parts, all_problems = [], []
    for p in paths:
        tr, problems = read_bag(p, cfg, progress, cache)
        parts.append(tr)
        all_problems += [(p, line) for line in problems]
    out = parts[0] if len(parts) == 1 and _as_concatenated(parts[0]) else (
        Transitions.concatenate(parts))
    if not len(out):
        detail = '; '.join(f'{p}: {line}' for p, line in all_problems)
        raise BagError(
            f'no transitions could be extracted from {", ".join(map(str, paths))}:'
            f' {detail or "no consecutive joint_states pairs"}'
        )
    for p, line in all_problems:
        log.warning('bag %s: %s', p, line)
    return out


def _as_concatenated(tr: Transitions) -> bool:
    """
    Whether one bag's transitions are what concatenating them alone would make (not copied then).

    Writable, contiguous arrays (the reader's, made for them alone; not a cache's read-only views)
    with episodes already numbered 0..E-1 in runs.
    """
    arrays = [getattr(tr, name) for name in COLUMNS]
    if not all(a.flags.writeable and a.flags.c_contiguous for a in arrays):
        return False
    return tr.episodes.dtype == np.int64 and bool(
        np.array_equal(np.cumsum(tr.episode_starts) - 1, tr.episodes))


@dataclass(frozen=True)
class StateLog:
    """
    A bag's joint_states as the robot sent them and the commands it logged (for deploy-check).

    ``name_orders`` counts the joint-name lists of the state messages in message order (the order
    a controller reading by index would take them in).
    """

    path: Path
    states: StateStream
    commands: Stream | None
    name_orders: dict[tuple[str, ...], int]
    notes: list[str]

    @property
    def main_order(self) -> tuple[tuple[str, ...], int]:
        """Return the joint-name list most state messages carry, and how many carry it."""
        if not self.name_orders:
            return (), 0
        return max(self.name_orders.items(), key=lambda kv: kv[1])


def read_state_log(path: str | Path, cfg: ReadsBagSections, cache: Path | None = None) -> StateLog:
    """
    Return a bag's states (by joint name, in bag-time order), its commands and its name lists.

    ``cache``: a folder where the state log is kept once read, as :func:`read_bag` keeps
    transitions (:mod:`poem_ros.bags.state_cache`).

    :raises BagError: as :func:`read_bag`.
    """
    if cache is not None:
        return cached_state_log(path, cfg, cache, read_state_log, StateLog)
    contents = _load(path, cfg)
    if contents.fatal:
        raise BagError(contents.fatal[0])
    assert contents.states is not None
    return StateLog(Path(path), contents.states, contents.streams.get(COMMAND_TYPE),
                    dict(contents.name_orders), contents.notes)


def bag_info(path: str | Path, cfg: ReadsBagSections, cache: Path | None = None) -> dict[str, Any]:
    """
    Return a JSON-able summary.

    storage, topics (type, count), duration, episodes, transitions, problems; with a ``cache``
    folder also whether the bag's transitions are kept there (``cache``: the file and ``current``,
    ``absent`` or why it would not be used) and its state log, deploy-check's
    (``state_log_cache``, the same).

    Only a bag that cannot be opened raises; anything that stops transitions being read is
    listed under ``problems``.
    """
    contents = _load(path, cfg)
    problems = list(contents.fatal)
    episodes = transitions = 0
    sync: list[dict[str, Any]] = []
    if not problems and contents.states is not None:
        st = contents.streams
        sync = episode_sync(
            contents.states,
            cfg,
            rewards=st.get(REWARD_TYPE),
            events=st.get(EPISODE_TYPE),
            commands=st.get(COMMAND_TYPE),
        )
        tr, found = _align(contents, cfg, hand_over=True)  # the streams let go once used
        episodes, transitions = tr.num_episodes, len(tr)
        problems += found
        del tr
    return {
        'path': str(contents.path),
        'storage': contents.storage,
        'compression': contents.compression,
        'topics': contents.topics,
        'messages': contents.message_count,
        'duration_s': contents.duration_s,
        'episodes': episodes,
        'transitions': transitions,
        'expected_topics': topic_names(cfg).types(),
        'custom_data_keys': sorted(contents.custom_data),
        'sync_summary': sync_summary(sync),
        'sync': sync,
        'problems': problems,
    } | ({'cache': _cache_state(path, cfg, cache),
          'state_log_cache': state_log_cache(path, cfg, cache)} if cache is not None else {})


def _cache_state(path: str | Path, cfg: ReadsBagSections, folder: Path) -> dict[str, str]:
    """Return a bag's cache file under ``folder`` and whether it would be used."""
    key = cache_key(path, cfg)
    file = cache_file(path, folder, key)
    return cache_state(file, lambda: load_cached(file, key, path, cfg))


def sync_summary(sync: list[dict[str, Any]]) -> dict[str, Any]:
    """
    Return the per-episode sync figures in a few numbers.

    The slowest and the median state rate, the largest state gap, the median command rate and lag,
    and the episodes where no command was recorded.
    """
    if not sync:
        return {'episodes': 0}
    rate = np.array([e['state_hz'] for e in sync])
    out: dict[str, Any] = {'episodes': len(sync), 'state_hz_min': float(rate.min()),
                           'state_hz_median': float(np.median(rate)),
                           'max_state_gap_ms': float(max(e['max_state_gap_ms'] for e in sync)),
                           'command_hz_median': float(np.median([e['command_hz'] for e in sync])),
                           'episodes_without_commands': sum(1 for e in sync if not e['commands'])}
    lags = np.array([e.get('command_lag_ms', np.nan) for e in sync], dtype=np.float64)
    if np.isfinite(lags).any():
        out['command_lag_ms_median'] = float(np.nanmedian(lags))
    return out
