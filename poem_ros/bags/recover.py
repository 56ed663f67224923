"""
Salvage a bag whose writer died (SIGKILL, power loss, a full disk): `poem bag recover`.

An MCAP file is a magic, then records one after another (opcode, length, content); the summary at
its end is what a killed writer never wrote, and without it rosbags reads nothing. This module
walks the records from the start, keeps every chunk that arrived whole (schemas, channels and
messages inside it) and stops at the first truncated record, then writes what it found as a new,
finished bag. A sqlite3 bag keeps the rows committed before the kill (the recorder commits every
``recorder.flush_every_s``): they are read from a copy of the database and its journal (sqlite
rolls the unfinished transaction back there, never in the source) and written as a new bag the same
way.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
import shutil
import sqlite3
import struct
import tempfile

from poem_ros.bags.writer import BagWriter
from poem_ros.errors import BagError
from rosbags.rosbag2.storage_mcap import decompress

try:
    from compression import zstd  # Python 3.14
except ImportError:
    from backports import zstd  # what rosbags itself decompresses with before 3.14

__all__ = ['Salvaged', 'salvage_mcap', 'salvage_sqlite3', 'recover_bag']

_MAGIC = b'\x89MCAP0\r\n'
_ZSTD = b'\x28\xb5\x2f\xfd'
"""A zstd frame's magic: a payload of a message-compressed bag (a CDR payload starts with its
encapsulation)."""
_SCHEMA, _CHANNEL, _MESSAGE, _CHUNK = 0x03, 0x04, 0x05, 0x06


@dataclass
class Salvaged:
    """
    What a truncated MCAP still holds.

    Message types by channel, messages in file order, whole chunks read.
    """

    topics: dict[int, tuple[str, str]]
    messages: list[tuple[int, int, bytes]]
    chunks: int
    truncated: bool


def _string(buf: memoryview, at: int) -> tuple[str, int]:
    """Return a u32-length-prefixed UTF-8 string and the offset after it."""
    (n,) = struct.unpack_from('<I', buf, at)
    return bytes(buf[at + 4:at + 4 + n]).decode(), at + 4 + n


def _records(buf: memoryview, at: int, end: int):
    """
    (opcode, content) of the whole records in buf[at:end].

    And finally the offset where they stopped.
    """
    while at + 9 <= end:
        op, length = struct.unpack_from('<BQ', buf, at)
        if at + 9 + length > end:
            break
        yield op, buf[at + 9:at + 9 + length]
        at += 9 + length
    yield None, at


def _take(op: int, content: memoryview, schemas: dict[int, str], out: Salvaged) -> None:
    """Keep a schema, channel or message record."""
    if op == _SCHEMA:
        (sid,) = struct.unpack_from('<H', content, 0)
        schemas[sid] = _string(content, 2)[0]
    elif op == _CHANNEL:
        cid, sid = struct.unpack_from('<HH', content, 0)
        topic, _ = _string(content, 4)
        out.topics[cid] = (topic, schemas.get(sid, ''))
    elif op == _MESSAGE:
        cid, _, log_time, _ = struct.unpack_from('<HIQQ', content, 0)
        out.messages.append((cid, log_time, bytes(content[22:])))


def salvage_mcap(path: Path) -> Salvaged:
    """Every message of the whole records (and whole chunks) of an MCAP file, however it ended."""
    data = memoryview(Path(path).read_bytes())
    if bytes(data[:8]) != _MAGIC:
        raise BagError(f'{path} is not an MCAP file (no magic at its start); nothing to recover')
    out, schemas = Salvaged({}, [], 0, False), {}
    stopped = len(data)
    for op, content in _records(data, 8, len(data)):
        if op is None:
            stopped = content
            break
        if op == _CHUNK:
            _, _, size, crc = struct.unpack_from('<QQQI', content, 0)
            compression, at = _string(content, 28)
            (n,) = struct.unpack_from('<Q', content, at)
            try:
                inner = memoryview(
                    decompress(bytes(content[at + 8:at + 8 + n]), compression, size, crc)
                )
            except (
                Exception
            ):  # noqa: BLE001 - a damaged chunk ends the salvage like a truncated one
                out.truncated = True
                return out
            for iop, icontent in _records(inner, 0, len(inner)):
                if iop is None:
                    break
                _take(iop, icontent, schemas, out)
            out.chunks += 1
        else:
            _take(op, content, schemas, out)
    out.truncated = stopped < len(data)
    return out


def salvage_sqlite3(path: Path) -> Salvaged:
    """
    Return the committed rows of a sqlite3 bag whose writer died.

    Read from a copy (with its hot journal, rolled back there) so that the source stays as it was.
    """
    with tempfile.TemporaryDirectory(prefix='poem-recover-') as tmp:
        copy = Path(tmp) / path.name
        for suffix in ('', '-journal', '-wal'):
            if Path(f'{path}{suffix}').is_file():
                shutil.copyfile(f'{path}{suffix}', f'{copy}{suffix}')
        try:
            with sqlite3.connect(copy) as db:
                topics = {
                    int(i): (str(n), str(t))
                    for i, n, t in db.execute('SELECT id, name, type FROM topics')
                }
                rows = db.execute(
                    'SELECT topic_id, timestamp, data FROM messages ORDER BY timestamp, id'
                ).fetchall()
        except sqlite3.Error as exc:
            raise BagError(f'{path}: not a readable rosbag2 sqlite3 database ({exc})') from None
    messages = [(int(c), int(t), zstd.decompress(bytes(d)) if bytes(d[:4]) == _ZSTD else bytes(d))
                for c, t, d in rows]
    return Salvaged(topics=topics, messages=messages, chunks=0, truncated=False)


def recover_bag(source: Path, out: Path) -> dict[str, object]:
    """
    Write what the files of ``source`` still hold as a finished bag at ``out``.

    ``source`` is an unfinished bag directory or one MCAP or sqlite3 file; it is left as it is.
    """
    source = Path(source)
    files = (
        sorted([*source.rglob('*.mcap'), *source.rglob('*.db3')]) if source.is_dir() else [source]
    )
    if not files:
        raise BagError(f'no .mcap or .db3 file in {source}: nothing to recover')
    found = [salvage_sqlite3(f) if f.suffix == '.db3' else salvage_mcap(f) for f in files]
    writer = BagWriter(out)
    counts: dict[str, int] = {}
    with writer:
        for part in found:
            for topic, msgtype in part.topics.values():
                writer.add_connection(topic, msgtype)
            for cid, log_time, raw in part.messages:
                topic = part.topics[cid][0]
                writer.write(topic, log_time, raw)
                counts[topic] = counts.get(topic, 0) + 1
    return {'path': str(out), 'messages': counts, 'chunks': sum(p.chunks for p in found),
            'truncated': any(p.truncated for p in found), 'files': [str(f) for f in files]}
