"""
Hostile and damaged bags: one BagError line each, never a hang, a traceback or an empty bag.

A FIFO, a device or a directory where a bag file should be; metadata.yaml or a stored config that
would expand, recurse or not decode; MCAP records that are whole but malformed; an unfinished bag
with nothing to salvage. Every call that would block or expand without the checks runs under a
deadline (SIGALRM), so a regression fails instead of hanging the suite.
"""

from __future__ import annotations

from collections.abc import Iterator
import contextlib
import os
from pathlib import Path
import shutil
import signal
import sqlite3
import struct
from typing import Any

from poem_ros.bags import (bag_custom_data, bag_info, BagError, BagWriter, CONFIG_KEY,
                           read_transitions, topic_names, write_bag)
from poem_ros.bags.files import read_regular, require_regular
from poem_ros.bags.layout import typestore
from poem_ros.bags.reader import bag_config_text
from poem_ros.bags.recover import recover_bag, salvage_mcap, salvage_sqlite3
from poem_ros.envs.generators import generate
from poem_ros.settings import load_setup
import pytest
import yaml

F64 = 'std_msgs/msg/Float64'
MAGIC = b'\x89MCAP0\r\n'
LAUGHS = '[&a [lol,lol,lol,lol,lol,lol,lol,lol,lol], ' + ', '.join(
    f'&{c} [{",".join(["*" + p] * 9)}]' for p, c in zip('abcd', 'bcde')) + ']'
"""A "billion laughs" of five levels (9**5 strings once expanded): small enough that the code as it
was expands it without harm and then fails the test, as the full nine levels would, by hours."""
DEEP_LIST = '[' * 5000 + ']' * 5000
DEEP_MAP = '{a: ' * 5000 + '1' + '}' * 5000


class _Late(Exception):
    """A call ran past its deadline (it would have hung)."""


@contextlib.contextmanager
def deadline(seconds: int = 20) -> Iterator[None]:
    """Raise _Late in the block after ``seconds`` (SIGALRM interrupts a blocking read)."""
    def late(signum: int, frame: Any) -> None:
        raise _Late(f'still running after {seconds} s')
    old = signal.signal(signal.SIGALRM, late)
    signal.alarm(seconds)
    try:
        yield
    finally:
        signal.alarm(0)
        signal.signal(signal.SIGALRM, old)


def one_line(exc: pytest.ExceptionInfo[BagError], *fragments: str) -> None:
    """Assert a one-line message holding every fragment."""
    msg = str(exc.value)
    assert '\n' not in msg, msg
    for fragment in fragments:
        assert fragment in msg, (fragment, msg)


@pytest.fixture
def cfg() -> Any:
    """Return the default (pendulum) config."""
    return load_setup()


@pytest.fixture
def fifo(tmp_path: Path) -> Iterator[tuple[Path, int]]:
    """
    Yield a FIFO holding 8 bytes, and a descriptor that keeps it open for writing.

    A reader that opened it would get the 8 bytes and then block for ever; the test reads them
    back afterwards to show that nobody did.
    """
    path = tmp_path / 'pipe.mcap'
    os.mkfifo(path)
    fd = os.open(path, os.O_RDWR | os.O_NONBLOCK)
    os.write(fd, MAGIC)
    try:
        yield path, fd
    finally:
        os.close(fd)


def unread(fd: int) -> None:
    """Assert that the FIFO still holds the 8 bytes it was given."""
    assert os.read(fd, 64) == MAGIC


def _raw(k: float) -> bytes:
    """Return a serialised std_msgs/Float64."""
    return typestore().serialize_cdr(typestore().types[F64](data=float(k)), F64)


def _unfinished_mcap(tmp_path: Path, chunks: int, per_chunk: int = 3,
                     compression: str | None = None) -> bytes:
    """Return the bytes of an MCAP file as a killed writer leaves it after ``chunks`` flushes."""
    names = topic_names(load_setup())
    writer = BagWriter(tmp_path / f'live{chunks}', names, compression=compression)
    writer.start()
    for c in range(chunks):
        for k in range(per_chunk):
            writer.write(names.reward, c * 100 + k, _raw(c * per_chunk + k))
        writer.flush()
    data = next((tmp_path / f'live{chunks}.partial').rglob('*.mcap')).read_bytes()
    writer.close()
    return data


def _records(data: bytes) -> list[tuple[int, int, int]]:
    """Return (offset, opcode, length) of the top-level records of an MCAP file."""
    out, at = [], 8
    while at + 9 <= len(data):
        op, n = struct.unpack_from('<BQ', data, at)
        out.append((at, op, n))
        at += 9 + n
    return out


def _record(op: int, content: bytes) -> bytes:
    """Return one MCAP record."""
    return struct.pack('<BQ', op, len(content)) + content


def _string(s: bytes) -> bytes:
    """Return an MCAP string field."""
    return struct.pack('<I', len(s)) + s


HEADER = _record(0x01, _string(b'ros2') + _string(b'test'))
SCHEMA = _record(0x03, struct.pack('<H', 1) + _string(F64.encode()) + _string(b'ros2msg')
                 + _string(b'float64 data'))


def _channel(topic: bytes = b'/r', schema: int = 1, encoding: bytes = b'cdr') -> bytes:
    """Return a Channel record (id 1)."""
    return _record(0x04, struct.pack('<HH', 1, schema) + _string(topic) + _string(encoding)
                   + struct.pack('<I', 0))


def _message(channel: int = 1) -> bytes:
    """Return a Message record."""
    return _record(0x05, struct.pack('<HIQQ', channel, 0, 5, 5) + _raw(1.0))


def _chunk(records: bytes) -> bytes:
    """Return an uncompressed Chunk record holding ``records`` (no CRC)."""
    return _record(0x06, struct.pack('<QQQI', 5, 5, len(records), 0) + _string(b'')
                   + struct.pack('<Q', len(records)) + records)


def test_a_fifo_a_device_and_a_directory_are_refused_without_reading(
    tmp_path: Path, fifo: tuple[Path, int]
) -> None:
    path, fd = fifo
    with deadline():
        for target in (require_regular, read_regular):
            with pytest.raises(BagError) as err:
                target(path)
            one_line(err, 'pipe.mcap is a FIFO (named pipe), not a regular file')
        for device in ('/dev/null', '/dev/zero'):
            with pytest.raises(BagError) as err:
                read_regular(Path(device))
            one_line(err, f'{device} is a character device')
        with pytest.raises(BagError) as err:
            read_regular(tmp_path)
        one_line(err, 'is a directory')
        with pytest.raises(BagError) as err:
            read_regular(tmp_path / 'missing.mcap')
        one_line(err, 'not found')
    unread(fd)
    (tmp_path / 'small').write_bytes(b'12345')
    assert read_regular(tmp_path / 'small', limit=5) == b'12345'
    with pytest.raises(BagError) as err:
        read_regular(tmp_path / 'small', limit=4)
    one_line(err, 'holds 5 bytes, more than the 4')


def test_every_reader_of_bags_refuses_fifos_and_devices(
    tmp_path: Path, cfg: Any, fifo: tuple[Path, int]
) -> None:
    path, fd = fifo
    bare = tmp_path / 'bare'  # no metadata.yaml, a FIFO among its storage files
    bare.mkdir()
    (bare / 'zero.mcap').symlink_to('/dev/zero')
    listed = tmp_path / 'listed'  # metadata.yaml lists a FIFO
    write_bag(listed, generate(cfg, episodes=2, steps=3, seed=0), cfg)
    (listed / 'listed.mcap').unlink()
    os.symlink(path, listed / 'listed.mcap')
    meta = tmp_path / 'meta'  # metadata.yaml itself a FIFO
    meta.mkdir()
    os.symlink(path, meta / 'metadata.yaml')
    cases = {path: 'is a FIFO (named pipe), not a bag', Path('/dev/null'): 'character device',
             bare: 'zero.mcap is a character device', listed: 'listed.mcap is a FIFO',
             meta: 'metadata.yaml is a FIFO'}
    with deadline():
        for bag, fragment in cases.items():
            for read in (lambda b: bag_info(b, cfg), lambda b: read_transitions([b], cfg),
                         bag_custom_data):
                with pytest.raises(BagError) as err:
                    read(bag)
                one_line(err, fragment)
    unread(fd)


def _hostile_metadata(bag: Path, edit: str) -> None:
    """Rewrite a bag's metadata.yaml as one of the hostile variants."""
    meta = bag / 'metadata.yaml'
    text = meta.read_text()
    doc = yaml.safe_load(text)
    info = doc['rosbag2_bagfile_information']
    if edit == 'laughs':
        meta.write_text(text.replace('  custom_data:\n', f'  custom_data:\n    x: {LAUGHS}\n', 1))
    elif edit == 'self-reference':
        meta.write_text(text.replace('  custom_data:\n', '  custom_data:\n    x: &x [*x]\n', 1))
    elif edit in ('deep list', 'deep map'):
        meta.write_text(text + f'deep: {DEEP_LIST if edit == "deep list" else DEEP_MAP}\n')
    elif edit == 'not UTF-8':
        meta.write_bytes(text.replace('compression_format', 'compression_\xff').encode('latin-1'))
    else:
        key, value = {'custom_data a list': ('custom_data', ['a', 'b']),
                      'custom_data nested': ('custom_data', {'a': {'b': 'c'}}),
                      'relative_file_paths 5': ('relative_file_paths', 5),
                      'storage_identifier a list': ('storage_identifier', ['mcap']),
                      'compression_mode a number': ('compression_mode', 3),
                      'topics a mapping': ('topics_with_message_count', {'a': 1}),
                      'duration a number': ('duration', 5)}.get(edit, (None, None))
        if key is None:  # a field inside the first topic's entry
            first = info['topics_with_message_count'][0]
            if edit == 'topic type a list':
                first['topic_metadata']['type'] = ['a']
            elif edit == 'topic name a number':  # rosbags' YAML 1.2 reads 1e20 as a float
                first['topic_metadata']['name'] = '1e20'
            else:
                first['message_count'] = {'n': 1}
        else:
            info[key] = value
        meta.write_text(yaml.safe_dump(doc))


@pytest.mark.parametrize('edit, fragment', [
    ('laughs', 'YAML aliases'),
    ('self-reference', 'YAML aliases'),
    ('deep list', 'nested more than 32 levels'),
    ('deep map', 'nested more than 32 levels'),
    ('not UTF-8', 'not UTF-8 text'),
    ('custom_data a list', 'custom_data must be a mapping of strings to strings, not a list'),
    ('custom_data nested', 'custom_data must be a mapping of strings to strings, not a mapping'),
    ('relative_file_paths 5', 'relative_file_paths must be a list of file names, not an int'),
    ('storage_identifier a list', 'storage_identifier must be a string, not a list'),
    ('compression_mode a number', 'compression_mode must be a string, not an int'),
    ('topics a mapping', 'topics_with_message_count must be a list, not a mapping'),
    ('topic type a list', 'topics_with_message_count[0] must hold topic_metadata'),
    ('message count a mapping', 'topics_with_message_count[0] must hold topic_metadata'),
    ('topic name a number', 'topics_with_message_count[0] must hold topic_metadata (an absolute'),
    ('duration a number', 'duration must be a mapping with an integer nanoseconds'),
])
def test_hostile_metadata_is_one_bag_error_line(
    tmp_path: Path, cfg: Any, edit: str, fragment: str
) -> None:
    bag = tmp_path / 'bag'
    write_bag(bag, generate(cfg, episodes=2, steps=3, seed=0), cfg)
    _hostile_metadata(bag, edit)
    with deadline():
        for read in (lambda b: bag_info(b, cfg), lambda b: read_transitions([b], cfg),
                     bag_custom_data):
            with pytest.raises(BagError) as err:
                read(bag)
            one_line(err, f'bag {bag}', fragment)


@pytest.mark.parametrize('stored, fragment', [
    (f'/**:\n  ros__parameters:\n    topics:\n      joints: {LAUGHS}\n', 'YAML aliases'),
    ('x: &x [*x]\n', 'YAML aliases'),
    (DEEP_LIST, 'nested more than 32 levels'),
    (DEEP_MAP, 'nested more than 32 levels'),
])
def test_a_hostile_stored_config_is_one_bag_error_line(
    tmp_path: Path, cfg: Any, stored: str, fragment: str
) -> None:
    bag = tmp_path / 'bag'
    write_bag(bag, generate(cfg, episodes=2, steps=3, seed=0), cfg)
    custom = bag_custom_data(bag)
    assert bag_config_text(custom, bag) == custom[CONFIG_KEY]  # the config as written
    with deadline():
        with pytest.raises(BagError) as err:
            bag_config_text({CONFIG_KEY: stored}, bag)
    one_line(err, f'bag {bag}: its stored config', fragment, '--config FILE')
    assert bag_config_text({}, bag) is None


def test_nothing_salvageable_is_an_error_and_no_bag(tmp_path: Path) -> None:
    data = _unfinished_mcap(tmp_path, chunks=1)
    at, op, n = next(r for r in _records(data) if r[1] == 0x06)
    source = tmp_path / 'killed'
    source.mkdir()
    (source / 'killed.mcap').write_bytes(data[:at + 9 + n // 2])  # cut inside the only chunk
    before = (source / 'killed.mcap').read_bytes()
    with pytest.raises(BagError) as err:
        recover_bag(source, tmp_path / 'out')
    one_line(err, 'nothing to recover', f'inside the Chunk record at byte {at}', 'no bag written')
    assert not (tmp_path / 'out').exists() and not (tmp_path / 'out.partial').exists()
    assert (source / 'killed.mcap').read_bytes() == before
    (source / 'killed.mcap').write_bytes(MAGIC + HEADER + SCHEMA + _channel())
    with pytest.raises(BagError, match='no message record in'):
        recover_bag(source, tmp_path / 'out')
    assert not (tmp_path / 'out').exists()


def test_recover_refuses_fifos_and_devices_without_reading(
    tmp_path: Path, fifo: tuple[Path, int]
) -> None:
    path, fd = fifo
    holding = tmp_path / 'holding'
    holding.mkdir()
    os.symlink(path, holding / 'bag_0.mcap')
    zero = tmp_path / 'zero'
    zero.mkdir()
    (zero / 'bag_0.db3').symlink_to('/dev/zero')
    journal = tmp_path / 'journal'
    journal.mkdir()
    with sqlite3.connect(journal / 'bag_0.db3'):
        pass
    os.symlink(path, journal / 'bag_0.db3-journal')
    cases = {path: 'is a FIFO (named pipe)', holding: 'bag_0.mcap is a FIFO',
             Path('/dev/zero'): '/dev/zero is a character device',
             zero: 'bag_0.db3 is a character device', journal: 'bag_0.db3-journal is a FIFO',
             tmp_path / 'missing': 'not found'}
    with deadline():
        for source, fragment in cases.items():
            with pytest.raises(BagError) as err:
                recover_bag(source, tmp_path / 'out')
            one_line(err, fragment)
    unread(fd)
    assert not (tmp_path / 'out').exists()


@pytest.mark.parametrize('records, fragment', [
    pytest.param(HEADER + _record(0x03, b'\x01'),
                 'Schema record at byte 33: its schema id needs 2 byte(s)', id='short-schema'),
    pytest.param(HEADER + _record(0x03, struct.pack('<HI', 1, 1000) + b'x'),
                 'its schema name needs 1000', id='string-past-record'),
    pytest.param(HEADER + SCHEMA + _channel() + _message(7),
                 'a message on channel 7, which no Channel', id='undefined-channel'),
    pytest.param(HEADER + SCHEMA + _channel(b'/\xff\xfe') + _message(),
                 'its topic is not UTF-8', id='non-utf8-topic'),
    pytest.param(HEADER + _channel() + _message(),
                 'names schema 1, which no Schema record', id='undefined-schema'),
    pytest.param(HEADER + SCHEMA + _channel(schema=0), 'has no schema', id='no-schema'),
    pytest.param(HEADER + SCHEMA + _channel(encoding=b'json'),
                 "message encoding 'json', not 'cdr'", id='not-cdr'),
    pytest.param(HEADER + SCHEMA + _channel() + _channel(b'/other'),
                 'channel 1 is defined again', id='channel-redefined'),
    pytest.param(HEADER + _chunk(SCHEMA + _channel() + _message()[:-3]),
                 'end in a cut record', id='cut-inside-whole-chunk'),
    pytest.param(HEADER + _chunk(SCHEMA + _channel() + _message(2)),
                 'of the records of the chunk at byte', id='undefined-channel-in-chunk'),
])
def test_malformed_records_are_one_bag_error_line_and_no_bag(
    tmp_path: Path, records: bytes, fragment: str
) -> None:
    bad = tmp_path / 'bad.mcap'
    bad.write_bytes(MAGIC + records)
    with pytest.raises(BagError) as err:
        salvage_mcap(bad)
    one_line(err, 'malformed MCAP', fragment)
    with pytest.raises(BagError):
        recover_bag(bad, tmp_path / 'out')
    assert not (tmp_path / 'out').exists() and not (tmp_path / 'out.partial').exists()


def test_the_same_records_whole_are_recovered(tmp_path: Path) -> None:
    good = tmp_path / 'good.mcap'
    good.write_bytes(MAGIC + HEADER + _chunk(SCHEMA + _channel() + _message()) + SCHEMA
                     + _channel() + _message())
    part = salvage_mcap(good)
    assert part.topics == {1: ('/r', F64)} and part.chunks == 1 and not part.truncated
    assert part.messages == [(1, 5, _raw(1.0))] * 2
    report = recover_bag(good, tmp_path / 'out')
    assert report['messages'] == {'/r': 2} and report['stopped'] == {}


def test_a_finished_mcap_is_not_truncated_and_a_damaged_chunk_ends_the_salvage(
    tmp_path: Path,
) -> None:
    data = _unfinished_mcap(tmp_path, chunks=3)
    finished = next((tmp_path / 'live3').rglob('*.mcap'))
    whole = salvage_mcap(finished)
    assert len(whole.messages) == 9 and not whole.truncated and whole.stopped == ''
    chunks = [r for r in _records(data) if r[1] == 0x06]
    damaged = bytearray(data)
    size_at = chunks[1][0] + 9 + 16  # the second chunk's uncompressed size
    damaged[size_at:size_at + 8] = struct.pack('<Q', chunks[1][2] * 2)
    (tmp_path / 'damaged.mcap').write_bytes(bytes(damaged))
    part = salvage_mcap(tmp_path / 'damaged.mcap')
    assert part.messages == whole.messages[:3] and part.truncated and part.chunks == 1
    assert f'the chunk at byte {chunks[1][0]} is damaged (ReaderError' in part.stopped


def test_a_malformed_sqlite3_row_is_one_bag_error_line(tmp_path: Path) -> None:
    cfg = load_setup()
    write_bag(tmp_path / 'bag', generate(cfg, episodes=2, steps=3, seed=0), cfg, storage='sqlite3')
    db = next((tmp_path / 'bag').glob('*.db3'))
    assert len(salvage_sqlite3(db).messages) > 2
    for sql, fragment in [
        ("UPDATE messages SET data = X'28B52FFD6A756E6B' WHERE id = 2",
         'messages row 2: its data start like a zstd frame but do not decompress'),
        ('UPDATE messages SET topic_id = 99 WHERE id = 2', 'topic id 99 is not in the topics'),
        ("UPDATE messages SET data = 'text' WHERE id = 2", 'an integer timestamp and a blob'),
        ("UPDATE topics SET name = CAST(X'B1B2' AS TEXT)", 'not a readable rosbag2 sqlite3'),
        ('UPDATE messages SET timestamp = -5 WHERE id = 2', 'timestamp -5 is not a time'),
    ]:
        bad = tmp_path / 'bad.db3'
        shutil.copyfile(db, bad)
        with sqlite3.connect(bad) as con:
            con.execute(sql)
        with pytest.raises(BagError) as err:
            salvage_sqlite3(bad)
        one_line(err, fragment)
        bad.unlink()


def test_a_cut_compressed_mcap_gives_back_a_prefix_or_refuses_to_write_nothing(
    tmp_path: Path,
) -> None:
    data = _unfinished_mcap(tmp_path, chunks=3, compression='storage')
    cut = tmp_path / 'cut' / 'bag.mcap'
    cut.parent.mkdir()
    counts = set()
    for end in range(len(data), 8, -max(1, len(data) // 97)):
        cut.write_bytes(data[:end])
        part = salvage_mcap(cut)
        counts.add(len(part.messages))
        assert [m[2] for m in part.messages] == [_raw(k) for k in range(len(part.messages))]
        if not part.messages:
            with pytest.raises(BagError, match='nothing to recover'):
                recover_bag(cut.parent, tmp_path / 'out')
    assert counts == {0, 3, 6, 9}
