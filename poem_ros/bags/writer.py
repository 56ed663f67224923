"""
Write rosbag2 bags in the poem_ros layout: whole Transitions, or a stream of raw messages.

Bags are written into ``<path>.partial/`` and renamed to ``<path>`` only when complete, so a
reader never sees half a bag; a failed write leaves nothing behind.
"""

from __future__ import annotations

from dataclasses import dataclass, field
import os
from pathlib import Path
import shutil
import sqlite3
import threading
from typing import TYPE_CHECKING

import numpy as np
from poem_ros.bags.layout import (command_joints, COMMAND_TYPE, EPISODE_TYPE, EpisodeEvent,
                                  joint_state_fields, JOINT_STATE_TYPE, REWARD_TYPE, state_spec,
                                  StateSpec, topic_names, TopicNames, TRAJECTORY_TYPE, typestore)
from poem_ros.errors import BagError
from poem_ros.schema import dump_config
from rosbags.rosbag2 import CompressionFormat, CompressionMode, StoragePlugin, Writer, WriterError

if TYPE_CHECKING:
    from types import TracebackType

    from poem_ros.bags.sections import ReadsBagSections
    from poem_ros.core.dataset import Transitions
    from rosbags.interfaces import Connection

__all__ = ['BagStats', 'BagWriter', 'write_bag', 'CONFIG_KEY', 'LAYOUT_KEY', 'LAYOUT_VERSION']

CONFIG_KEY = 'poem_ros.config'
LAYOUT_KEY = 'poem_ros.layout'
LAYOUT_VERSION = '1'
EPISODE_GAP_NS = 1_000_000_000

_STORAGES = {'mcap': StoragePlugin.MCAP, 'sqlite3': StoragePlugin.SQLITE3}
_COMPRESSIONS = {
    None: CompressionMode.NONE,
    'none': CompressionMode.NONE,
    'file': CompressionMode.FILE,
    'message': CompressionMode.MESSAGE,
    'storage': CompressionMode.STORAGE,
}


@dataclass(frozen=True)
class BagStats:
    """What :func:`write_bag` wrote."""

    path: Path
    storage: str
    compression: str | None
    messages: dict[str, int]
    episodes: int
    transitions: int
    duration_s: float
    notes: tuple[str, ...] = field(default=())


def _staging(path: Path) -> Path:
    """Return the directory a bag is written in before it is renamed into place."""
    return path.with_name(path.name + '.partial')


class BagWriter:
    """
    Streaming writer of raw CDR messages, atomic on close, counting messages per topic.

    The recorder hands it the bytes of ``raw=True`` subscriptions; :func:`write_bag` feeds it
    serialised messages. With ``topics`` the four layout connections are added on open.
    """

    def __init__(
        self,
        path: str | Path,
        topics: TopicNames | None = None,
        *,
        storage: str = 'mcap',
        compression: str | None = None,
        custom_data: dict[str, str] | None = None,
    ) -> None:
        """Check the options; nothing is created until :meth:`open`."""
        self.path = Path(path)
        if storage not in _STORAGES:
            raise BagError(f"storage must be 'mcap' or 'sqlite3', got {storage!r}")
        if compression not in _COMPRESSIONS:
            raise BagError(
                f"compression must be None, 'file', 'message' or 'storage', got {compression!r}"
            )
        if compression == 'storage' and storage == 'sqlite3':
            raise BagError("compression 'storage' (chunk compression) needs storage 'mcap'; "
                           "use 'file' or 'message' with sqlite3")
        for key, value in (custom_data or {}).items():
            if not isinstance(key, str) or not isinstance(value, str):
                raise BagError(
                    f'custom_data keys and values must be strings, got {key!r}: {value!r}'
                )
        self.storage = storage
        self.compression = None if compression in (None, 'none') else compression
        self.topics = topics
        self.custom_data = dict(custom_data or {})
        self.counts: dict[str, int] = {}
        self.msgtypes: dict[str, str] = {}
        self._connections: dict[str, Connection] = {}
        self._writer: Writer | None = None
        self._lock = threading.Lock()

    def start(self) -> None:
        """Create the staging bag and add the layout connections."""
        if self._writer is not None:
            raise BagError(f'bag {self.path} is already open')
        if self.path.exists():
            raise BagError(
                f'output bag {self.path} exists already; choose another path or remove it'
            )
        staging = _staging(self.path)
        if staging.exists():
            raise BagError(
                f'{staging} exists (an interrupted or concurrent write?); remove it first'
            )
        try:
            staging.mkdir(parents=True)
            writer = Writer(staging / self.path.name, version=Writer.VERSION_LATEST,
                            storage_plugin=_STORAGES[self.storage])
            if self.compression:
                writer.set_compression(_COMPRESSIONS[self.compression], CompressionFormat.ZSTD)
            for key, value in self.custom_data.items():
                writer.set_custom_data(key, value)
            writer.open()
        except (OSError, WriterError) as exc:
            shutil.rmtree(staging, ignore_errors=True)
            raise BagError(f'cannot create bag {self.path}: {exc}') from None
        self._writer = writer
        try:
            for topic, msgtype in (self.topics.types() if self.topics else {}).items():
                self.add_connection(topic, msgtype)
        except BagError:
            self.abort()
            raise

    def add_connection(self, topic: str, msgtype: str) -> None:
        """Register a topic (message definitions come from the Jazzy typestore); idempotent."""
        if self._writer is None:
            raise BagError(f'bag {self.path} is not open')
        if topic in self.msgtypes:
            if self.msgtypes[topic] != msgtype:
                raise BagError(f'topic {topic} is already registered as {self.msgtypes[topic]}, '
                               f'not {msgtype}')
            return
        if msgtype not in typestore().types:
            raise BagError(f'unknown message type {msgtype!r} (not in the ROS 2 Jazzy typestore)')
        try:
            self._connections[topic] = self._writer.add_connection(
                topic, msgtype, typestore=typestore()
            )
        except WriterError as exc:
            raise BagError(f'cannot add topic {topic} to {self.path}: {exc}') from None
        self.msgtypes[topic] = msgtype
        self.counts[topic] = 0

    def write(self, topic: str, t_ns: int, raw: bytes | memoryview) -> None:
        """Append one serialised (CDR) message logged at ``t_ns`` nanoseconds."""
        conn = self._connections.get(topic)
        if conn is None or self._writer is None:
            raise BagError(f'topic {topic} is not registered in the open bag {self.path}')
        with self._lock:
            try:
                self._writer.write(conn, int(t_ns), raw)
            except (OSError, sqlite3.Error) as exc:
                raise self._write_failed(exc) from None
            self.counts[topic] += 1

    def flush(self) -> None:
        """
        Put every message written so far on disk as whole records.

        MCAP closes its pending chunk (rosbags would hold up to 1 MiB of messages in memory) and
        the file is fsynced; sqlite3 commits its open transaction (rosbags commits only on close).
        After a SIGKILL, `poem bag recover` gets back everything written before the last flush.
        """
        storage = getattr(self._writer, 'storage', None)
        if storage is None:
            return
        with self._lock:
            try:
                if hasattr(storage, 'close_chunk'):
                    if storage.chunk.bio.tell():
                        storage.close_chunk()
                    storage.bio.flush()
                    os.fsync(storage.bio.fileno())
                elif hasattr(storage, 'conn'):
                    storage.conn.commit()
            except (OSError, sqlite3.Error) as exc:
                raise self._write_failed(exc) from None

    def _write_failed(self, exc: OSError | sqlite3.Error) -> BagError:
        """
        Give the bag up after a failed write (disk full, device gone).

        Keeping what reached the disk.
        """
        self._writer = None
        why = getattr(exc, 'strerror', None) or exc
        return BagError(
            f'cannot write to bag {self.path} ({why}); what reached the disk is kept in '
            f'{_staging(self.path)}'
        )

    def write_message(self, topic: str, t_ns: int, msg: object) -> None:
        """Serialise a rosbags message of the topic's type and append it."""
        if topic not in self.msgtypes:
            raise BagError(f'topic {topic} is not registered in the bag {self.path}')
        self.write(topic, t_ns, typestore().serialize_cdr(msg, self.msgtypes[topic]))

    def close(self) -> Path:
        """Finish the bag and move it to its final path."""
        if self._writer is None:
            raise BagError(f'bag {self.path} is not open')
        writer, self._writer = self._writer, None
        staging = _staging(self.path)
        try:
            writer.close()
            (staging / self.path.name).rename(self.path)
            staging.rmdir()
        except (
            OSError,
            WriterError,
            sqlite3.Error,
        ) as exc:  # never delete recorded data to clean up after an error
            raise BagError(
                f'cannot finish bag {self.path} ({exc}); what reached the disk is kept in '
                f'{staging}'
            ) from None
        return self.path

    def abort(self) -> None:
        """Drop the unfinished bag and its staging directory."""
        writer, self._writer = self._writer, None
        if writer is not None:
            writer.abort()
            shutil.rmtree(_staging(self.path), ignore_errors=True)

    def __enter__(self) -> BagWriter:
        """Open when entering a ``with`` block."""
        self.start()
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        """Close on success, abort (remove the partial bag) on an exception."""
        if exc_type is None:
            self.close()
        else:
            self.abort()


def _episode_bounds(tr: Transitions) -> tuple[list[tuple[int, int]], list[str]]:
    """
    [start, stop) row ranges of the bag episodes: a new one after a flag or an id change.

    A state jump inside an episode cannot be written as one state stream, so it is an error;
    an episode whose last transition has no flag is written as truncated (and noted).
    """
    n = len(tr)
    flagged = tr.terminated | tr.truncated
    cut = np.zeros(n, dtype=bool)
    cut[:-1] = flagged[:-1] | (tr.episodes[1:] != tr.episodes[:-1])
    cut[-1] = n > 0
    jump = ~cut[:-1] & np.any(tr.next_states[:-1] != tr.states[1:], axis=1)
    if jump.any():
        i = int(np.flatnonzero(jump)[0])
        raise BagError(
            f"transition {i}: next_state differs from the next transition's state in "
            f'episode {int(tr.episodes[i])}; a bag holds each episode as one state stream'
        )
    stops = np.flatnonzero(cut) + 1
    starts = np.r_[0, stops[:-1]]
    unflagged = int(np.count_nonzero(cut & ~flagged))
    notes = (
        [f'{unflagged} episode(s) ended without a terminated/truncated flag: written as truncated']
        if unflagged
        else []
    )
    return list(zip(starts.tolist(), stops.tolist(), strict=True)), notes


def _stamp(t_ns: int) -> object:
    """Return a std_msgs/Header for a sim time in nanoseconds."""
    types = typestore().types
    time = types['builtin_interfaces/msg/Time'](
        sec=t_ns // 1_000_000_000, nanosec=t_ns % 1_000_000_000
    )
    return types['std_msgs/msg/Header'](stamp=time, frame_id='')


def _joint_state(t_ns: int, state: np.ndarray, effort: np.ndarray, spec: StateSpec) -> object:
    """
    Return the JointState of a state reached at ``t_ns`` by the action ``effort``.

    Empty at a start.
    """
    names, position, velocity = joint_state_fields(state, spec)
    return typestore().types[JOINT_STATE_TYPE](
        header=_stamp(t_ns),
        name=names,
        position=position,
        velocity=velocity,
        effort=np.asarray(effort, np.float64),
    )


def _array(msgtype: str, data: np.ndarray) -> object:
    """Return a Float64MultiArray / Int64MultiArray with an empty layout."""
    types = typestore().types
    return types[msgtype](
        layout=types['std_msgs/msg/MultiArrayLayout'](dim=[], data_offset=0), data=data
    )


def _command(msgtype: str, action: np.ndarray, spec: StateSpec, t_ns: int, dt_ns: int) -> object:
    """
    Return a command of the topic's type.

    A Float64MultiArray, or a JointTrajectory of one point (the effort per joint, time_from_start
    one step).
    """
    if msgtype != TRAJECTORY_TYPE:
        return _array(COMMAND_TYPE, action)
    types = typestore().types
    duration = types['builtin_interfaces/msg/Duration'](
        sec=dt_ns // 1_000_000_000, nanosec=dt_ns % 1_000_000_000
    )
    point = types['trajectory_msgs/msg/JointTrajectoryPoint'](
        positions=np.empty(0), velocities=np.empty(0), accelerations=np.empty(0),
        effort=np.asarray(action, np.float64), time_from_start=duration)
    return types[TRAJECTORY_TYPE](
        header=_stamp(t_ns), joint_names=command_joints(spec), points=[point]
    )


def _check_dims(tr: Transitions, spec: StateSpec) -> None:
    """Refuse transitions whose dimensions do not fit the configured joint mapping."""
    if tr.state_dim != spec.state_dim or tr.action_dim != spec.action_dim:
        raise BagError(
            f'transitions have state_dim {tr.state_dim} and action_dim {tr.action_dim}, '
            f'the config needs {spec.state_dim} and {spec.action_dim}'
        )


def _write_episode(bag: BagWriter, topics: TopicNames, spec: StateSpec, tr: Transitions, ep: int,
                   lo: int, hi: int, t0: int, dt_ns: int) -> int:
    """
    Publish rows [lo, hi) as episode ``ep`` from sim time t0, as the sim would.

    Returns its end time.
    """
    types = typestore().types
    bag.write_message(topics.joint_states, t0, _joint_state(t0, tr.states[lo], np.empty(0), spec))
    bag.write_message(
        topics.episode, t0, _array(EPISODE_TYPE, np.array([ep, EpisodeEvent.START], np.int64))
    )
    t = t0
    for i in range(lo, hi):
        bag.write_message(
            topics.commands, t + 1, _command(topics.command_type, tr.actions[i], spec, t, dt_ns)
        )
        t += dt_ns
        bag.write_message(
            topics.joint_states, t, _joint_state(t, tr.next_states[i], tr.actions[i], spec)
        )
        bag.write_message(topics.reward, t, types[REWARD_TYPE](data=float(tr.rewards[i])))
    ends = [EpisodeEvent.TERMINATED] if tr.terminated[hi - 1] else []
    if tr.truncated[hi - 1] or not tr.terminated[hi - 1]:
        ends.append(EpisodeEvent.TRUNCATED)
    for event in ends:
        bag.write_message(topics.episode, t, _array(EPISODE_TYPE, np.array([ep, event], np.int64)))
    return t


def write_bag(path: str | Path, transitions: Transitions, cfg: ReadsBagSections,
              storage: str = 'mcap',
              compression: str | None = None, custom_data: dict[str, str] | None = None,
              start_ns: int = 0) -> BagStats:
    """
    Write transitions as the sim would have published them (see ``layout``), atomically.

    :param path: the bag directory to create; it must not exist.
    :param transitions: the data, ordered by episode then time.
    :param cfg: the resolved config (a Setup: every section); it names topics and joints, gives
        dt, and all it holds is stored in the bag as custom_data ``poem_ros.config``.
    :param storage: 'mcap' or 'sqlite3'.
    :param compression: None, 'file', 'message' or 'storage' (zstd; 'storage' needs mcap).
    :param custom_data: further string metadata for the bag.
    :param start_ns: sim time of the first state.

    :return: BagStats with message counts per topic.

    :raises BagError: the path exists, the options are invalid, or the transitions do not fit.
    """
    spec, topics = state_spec(cfg), topic_names(cfg)
    _check_dims(transitions, spec)
    if not len(transitions):
        raise BagError(f'no transitions to write to {path}')
    dt_ns = round(float(cfg.system.dt) * 1e9)
    if dt_ns < 2:
        raise BagError(f'system.dt must be positive (at least 2 ns), got {cfg.system.dt}')
    bounds, notes = _episode_bounds(transitions)
    meta = {CONFIG_KEY: dump_config(cfg), LAYOUT_KEY: LAYOUT_VERSION, **(custom_data or {})}
    t0 = t_end = int(start_ns)
    with BagWriter(
        path, topics, storage=storage, compression=compression, custom_data=meta
    ) as bag:
        for ep, (lo, hi) in enumerate(bounds):
            t_end = _write_episode(bag, topics, spec, transitions, ep, lo, hi, t0, dt_ns)
            t0 = t_end + EPISODE_GAP_NS
    duration = (t_end - int(start_ns)) / 1e9
    return BagStats(path=Path(path), storage=storage, compression=bag.compression,
                    messages=dict(bag.counts), episodes=len(bounds), transitions=len(transitions),
                    duration_s=duration, notes=tuple(notes))
