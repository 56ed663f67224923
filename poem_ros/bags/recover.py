"""
Salvage a bag whose writer died (SIGKILL, power loss, a full disk): `poem bag recover`.

An MCAP file is a magic, then records one after another (opcode, length, content); the summary at
its end is what a killed writer never wrote, and without it rosbags reads nothing. This module
walks the records from the start, keeps every chunk that arrived whole (schemas, channels and
messages inside it) and stops at the first cut record (a length running past the end of the file)
or the first chunk that does not decompress to its size and checksum (the tail of a file the
filesystem extended before the data reached it), then writes what it found as a new, finished
bag. A record that is whole but malformed (a field running past its record, a non-UTF-8 string, a
message on a channel no Channel record defined) is no unfinished bag but a damaged or hostile one:
a :class:`~poem_ros.errors.BagError` line naming its byte, and nothing is written.

A sqlite3 bag keeps the rows committed before the kill (the recorder commits every
``recorder.flush_every_s``): they are read from a copy of the database and its journal (sqlite
rolls the unfinished transaction back there, never in the source) and written as a new bag the same
way. Only regular files are read (a FIFO or a device is refused without reading), and a bag that
holds no message is refused: no empty "finished" bag is written.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
import shutil
import sqlite3
import stat
import struct
import tempfile
from typing import Any

from poem_ros.bags.files import (kind_of, path_stat, read_regular, require_regular,
                                 require_storage_file)
from poem_ros.bags.writer import BagWriter
from poem_ros.errors import BagError
from rosbags.rosbag2.errors import ReaderError
from rosbags.rosbag2.storage_mcap import decompress

try:
    from compression import zstd  # Python 3.14
except ImportError:
    from backports import zstd  # what rosbags itself decompresses with before 3.14

__all__ = ['Salvaged', 'salvage_mcap', 'salvage_sqlite3', 'recover_bag']

_MAGIC = b'\x89MCAP0\r\n'
_ZSTD = b'\x28\xb5\x2f\xfd'
"""A zstd frame's magic: a payload of a message-compressed bag (a CDR payload starts with its
encapsulation, a zero byte)."""
_FOOTER, _SCHEMA, _CHANNEL, _MESSAGE, _CHUNK = 0x02, 0x03, 0x04, 0x05, 0x06
_NAMES = {0x01: 'Header', 0x02: 'Footer', 0x03: 'Schema', 0x04: 'Channel', 0x05: 'Message',
          0x06: 'Chunk', 0x07: 'MessageIndex', 0x08: 'ChunkIndex', 0x09: 'Attachment',
          0x0A: 'AttachmentIndex', 0x0B: 'Statistics', 0x0C: 'Metadata', 0x0D: 'MetadataIndex',
          0x0E: 'SummaryOffset', 0x0F: 'DataEnd'}
_DECOMPRESS_ERRORS = (ReaderError, zstd.ZstdError, RuntimeError, ValueError)
"""What rosbags' chunk decompression raises on damaged data (size or CRC mismatch, an unknown
compression; zstd; lz4's RuntimeError)."""


@dataclass
class Salvaged:
    """
    What a truncated MCAP (or the committed rows of a sqlite3 bag) still holds.

    Message types by channel, messages in file order, whole chunks read, whether the data ended
    before the file did, and where and why the salvage stopped ('' when it read everything).
    """

    topics: dict[int, tuple[str, str]]
    messages: list[tuple[int, int, bytes]]
    chunks: int
    truncated: bool
    stopped: str = field(default='')


class _Fields:
    """Little-endian fields of one record's content, each checked to lie inside the record."""

    def __init__(self, content: memoryview, where: str) -> None:
        """Read from the start of ``content``; ``where`` names the record in errors."""
        self.content, self.at, self.where = content, 0, where

    def take(self, n: int, what: str) -> memoryview:
        """Return the next ``n`` bytes, or raise when the record ends before them."""
        if self.at + n > len(self.content):
            raise BagError(f'{self.where}: its {what} needs {n} byte(s) at byte {self.at} of '
                           f'the record, which holds {len(self.content)}')
        self.at += n
        return self.content[self.at - n:self.at]

    def uint(self, fmt: str, what: str) -> int:
        """Return an unsigned integer of struct format ``fmt`` ('H', 'I' or 'Q')."""
        return int(struct.unpack('<' + fmt, self.take(struct.calcsize(fmt), what))[0])

    def string(self, what: str) -> str:
        """Return a u32-length-prefixed UTF-8 string."""
        raw = bytes(self.take(self.uint('I', what + ' length'), what))
        try:
            return raw.decode()
        except UnicodeDecodeError as exc:
            raise BagError(f'{self.where}: its {what} is not UTF-8 (byte {exc.start}: '
                           f'{raw[exc.start:exc.start + 1]!r})') from None

    def rest(self) -> bytes:
        """Return every byte after the fields read so far."""
        return bytes(self.content[self.at:])


def _split(buf: memoryview, at: int) -> tuple[list[tuple[int, int, memoryview]], int]:
    """
    Return the whole records from ``buf[at:]`` as (offset, opcode, content).

    Also the offset where they stopped: the end, a Footer's end, or a record cut by the end.
    """
    records = []
    while at + 9 <= len(buf):
        op, length = struct.unpack_from('<BQ', buf, at)
        if at + 9 + length > len(buf):
            break
        records.append((at, op, buf[at + 9:at + 9 + length]))
        at += 9 + length
        if op == _FOOTER:
            break
    return records, at


class _Walk:
    """The state of a salvage of one MCAP file: schemas and channels so far, and what it holds."""

    def __init__(self, path: Path) -> None:
        """Nothing read yet."""
        self.path = path
        self.schemas: dict[int, str] = {}
        self.out = Salvaged({}, [], 0, False)

    def where(self, op: int, at: int, chunk: int | None) -> str:
        """Name a record in errors: its kind and byte (in its chunk's records, if any)."""
        name = _NAMES.get(op, f'0x{op:02x}')
        inside = '' if chunk is None else f' of the records of the chunk at byte {chunk}'
        return f'{self.path}: malformed MCAP {name} record at byte {at}{inside}'

    def take(self, op: int, content: memoryview, where: str) -> None:
        """Keep a schema, channel or message record; refuse a malformed one."""
        f = _Fields(content, where)
        if op == _SCHEMA:
            sid = f.uint('H', 'schema id')
            if sid == 0:
                raise BagError(f'{where}: schema id 0 is reserved (no schema)')
            self.schemas[sid] = f.string('schema name')
        elif op == _CHANNEL:
            self._channel(f, where)
        elif op == _MESSAGE:
            cid, _ = f.uint('H', 'channel id'), f.uint('I', 'sequence')
            log_time, _ = f.uint('Q', 'log time'), f.uint('Q', 'publish time')
            if cid not in self.out.topics:
                raise BagError(f'{where}: a message on channel {cid}, which no Channel record '
                               'before it defined')
            self.out.messages.append((cid, log_time, f.rest()))

    def _channel(self, f: _Fields, where: str) -> None:
        """Keep a Channel record: its topic and the message type its schema names."""
        cid, sid = f.uint('H', 'channel id'), f.uint('H', 'schema id')
        topic, encoding = f.string('topic'), f.string('message encoding')
        f.take(f.uint('I', 'metadata length'), 'metadata')
        if sid not in self.schemas:
            raise BagError(f'{where}: channel {cid} ({topic}) names schema {sid}, which no Schema '
                           'record before it defined' if sid else
                           f'{where}: channel {cid} ({topic}) has no schema (its message type is '
                           'unknown)')
        if encoding != 'cdr':
            raise BagError(f'{where}: channel {cid} ({topic}) has message encoding {encoding!r}, '
                           "not 'cdr' (a rosbag2 bag holds CDR messages)")
        channel = (topic, self.schemas[sid])
        if self.out.topics.setdefault(cid, channel) != channel:
            raise BagError(f'{where}: channel {cid} is defined again as {channel}, it was '
                           f'{self.out.topics[cid]}')

    def chunk(self, content: memoryview, at: int) -> bool:
        """
        Take the records of a whole chunk.

        False (and the salvage stops there) when its data do not decompress to its size and
        checksum: a torn write, not a malformed record.
        """
        where = self.where(_CHUNK, at, None)
        f = _Fields(content, where)
        f.take(16, 'message start and end times')
        size, crc = f.uint('Q', 'uncompressed size'), f.uint('I', 'uncompressed CRC')
        compression = f.string('compression')
        data = bytes(f.take(f.uint('Q', 'records length'), 'records'))
        try:
            inner = memoryview(decompress(data, compression, size, crc))
        except _DECOMPRESS_ERRORS as exc:
            self.out.stopped = (f'the chunk at byte {at} is damaged ({type(exc).__name__}: '
                                f'{" ".join(str(exc).split())[:200]}); nothing after it was read')
            return False
        records, stop = _split(inner, 0)
        if stop != len(inner):
            raise BagError(f'{where}: its records end in a cut record at byte {stop} of '
                           f'{len(inner)}, though the chunk itself is whole')
        for iat, iop, icontent in records:
            self.take(iop, icontent, self.where(iop, iat, at))
        self.out.chunks += 1
        return True


def salvage_mcap(path: Path) -> Salvaged:
    """
    Every message of the whole records (and whole chunks) of an MCAP file, however it ended.

    :raises BagError: not a regular file, not an MCAP file, or a whole record that is malformed.
    """
    path = Path(path)
    data = memoryview(read_regular(path))
    if bytes(data[:8]) != _MAGIC:
        raise BagError(f'{path} is not an MCAP file (no magic at its start); nothing to recover')
    walk = _Walk(path)
    records, stop = _split(data, 8)
    for at, op, content in records:
        if op == _CHUNK and not walk.chunk(content, at):
            walk.out.truncated = True
            return walk.out
        if op != _CHUNK:
            walk.take(op, content, walk.where(op, at, None))
    footer = bool(records) and records[-1][1] == _FOOTER  # a finished file: its magic follows
    if stop < len(data) and not footer:
        walk.out.truncated, walk.out.stopped = True, _cut(data, stop)
    return walk.out


def _cut(data: memoryview, at: int) -> str:
    """Say where the records of a file stop: a record cut by the end of the file."""
    if at + 9 > len(data):
        return f'the file ends at byte {len(data)}, inside the header of the record at byte {at}'
    op, length = struct.unpack_from('<BQ', data, at)
    return (f'the file ends at byte {len(data)}, inside the {_NAMES.get(op, f"0x{op:02x}")} '
            f'record at byte {at} ({9 + length} bytes long)')


def salvage_sqlite3(path: Path) -> Salvaged:
    """
    Return the committed rows of a sqlite3 bag whose writer died.

    Read from a copy (with its hot journal, rolled back there) so that the source stays as it was.

    :raises BagError: not a regular file (nor its journal), not a rosbag2 database, a malformed
        row.
    """
    path = Path(path)
    require_storage_file(path)
    with tempfile.TemporaryDirectory(prefix='poem-recover-') as tmp:
        copy = Path(tmp) / path.name
        for suffix in ('', '-journal', '-wal'):
            if Path(f'{path}{suffix}').exists():
                try:
                    shutil.copyfile(f'{path}{suffix}', f'{copy}{suffix}')
                except OSError as exc:
                    raise BagError(f'cannot copy {path}{suffix}: {exc}') from None
        try:
            with sqlite3.connect(copy) as db:
                topics = db.execute('SELECT id, name, type FROM topics').fetchall()
                rows = db.execute(
                    'SELECT id, topic_id, timestamp, data FROM messages ORDER BY timestamp, id'
                ).fetchall()
        except (sqlite3.Error, UnicodeDecodeError) as exc:  # a non-UTF-8 name in a table, too
            raise BagError(f'{path}: not a readable rosbag2 sqlite3 database ({exc})') from None
    out = Salvaged(topics=_sqlite_topics(path, topics), messages=[], chunks=0, truncated=False)
    out.messages = [_sqlite_row(path, row, out.topics) for row in rows]
    return out


def _sqlite_topics(path: Path, rows: list[tuple[Any, ...]]) -> dict[int, tuple[str, str]]:
    """Return the topics table as id -> (name, type); a malformed row raises."""
    topics = {}
    for tid, name, msgtype in rows:
        if not isinstance(tid, int) or not isinstance(name, str) or not isinstance(msgtype, str):
            raise BagError(f'{path}: malformed topics row {tid!r}: expected an integer id, a name '
                           'and a type')
        topics[tid] = (name, msgtype)
    return topics


def _sqlite_row(path: Path, row: tuple[Any, ...], topics: dict[int, tuple[str, str]]
                ) -> tuple[int, int, bytes]:
    """Return a messages row as (topic id, time, CDR bytes), decompressed; a bad row raises."""
    rid, tid, t_ns, data = row
    where = f'{path}: malformed messages row {rid!r}'
    if tid not in topics:
        raise BagError(f'{where}: topic id {tid!r} is not in the topics table')
    if not isinstance(t_ns, int) or not isinstance(data, bytes):
        raise BagError(f'{where}: expected an integer timestamp and a blob, got '
                       f'{type(t_ns).__name__} and {type(data).__name__}')
    if not 0 <= t_ns < 1 << 64:
        raise BagError(f'{where}: timestamp {t_ns} is not a time in nanoseconds since 1970')
    if data[:4] != _ZSTD:
        return tid, t_ns, data
    try:
        return tid, t_ns, zstd.decompress(data)
    except zstd.ZstdError as exc:
        raise BagError(f'{where}: its data start like a zstd frame but do not decompress '
                       f'({exc})') from None


def _files(source: Path) -> list[Path]:
    """
    Return the storage files of a bag to recover: regular files only.

    A FIFO, a device or a directory among them is refused before anything is read.
    """
    mode = path_stat(source).st_mode
    if stat.S_ISREG(mode):
        return [source]
    if not stat.S_ISDIR(mode):
        raise BagError(f'{source} is {kind_of(mode)}: `poem bag recover` reads a bag directory or '
                       'one .mcap/.db3 file, regular files only')
    try:
        files = sorted(p for p in source.rglob('*') if p.suffix in ('.mcap', '.db3'))
    except OSError as exc:
        raise BagError(f'cannot list {source}: {exc.strerror or exc}') from None
    if not files:
        raise BagError(f'no .mcap or .db3 file in {source}: nothing to recover')
    for f in files:
        require_regular(f)
    return files


def recover_bag(source: Path, out: Path) -> dict[str, object]:
    """
    Write what the files of ``source`` still hold as a finished bag at ``out``.

    ``source`` is an unfinished bag directory or one MCAP or sqlite3 file; it is left as it is.

    :raises BagError: as :func:`salvage_mcap`, or when no message can be salvaged (no bag is
        written then).
    """
    source = Path(source)
    files = _files(source)
    found = [salvage_sqlite3(f) if f.suffix == '.db3' else salvage_mcap(f) for f in files]
    stopped = {str(f): p.stopped for f, p in zip(files, found) if p.stopped}
    if not any(p.messages for p in found):
        why = '; '.join(f'{f}: {s}' for f, s in stopped.items()) or (
            'no message record in ' + ', '.join(map(str, files)))
        raise BagError(f'nothing to recover from {source}: no whole message ({why}); no bag '
                       'written')
    counts: dict[str, int] = {}
    with BagWriter(out) as writer:
        for part in found:
            for topic, msgtype in part.topics.values():
                writer.add_connection(topic, msgtype)
            for cid, log_time, raw in part.messages:
                topic = part.topics[cid][0]
                writer.write(topic, log_time, raw)
                counts[topic] = counts.get(topic, 0) + 1
    return {'path': str(out), 'messages': counts, 'chunks': sum(p.chunks for p in found),
            'truncated': any(p.truncated for p in found), 'stopped': stopped,
            'files': [str(f) for f in files]}
