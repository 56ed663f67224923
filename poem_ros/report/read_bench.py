"""
How fast a bag is read (`poem bench read BAG`): rosbags' raw records, rosbags' messages, poem's.

On the same bag, in one run, one after another: rosbags iterating the raw records of the layout
topics (joint_states, reward, episode, commands: what poem reads), rosbags iterating and
deserialising every one of them, and poem reading the bag to transitions
(:func:`~poem_ros.bags.reader.read_bag`, which pauses the garbage collector while it reads: in a
process that has loaded torch a full collection scans a million objects, and rosbags makes objects
per message). The raw iteration is timed both ways; poem's read also when it writes its cache
(:mod:`poem_ros.bags.cache`, in a temporary folder) and from that cache. Each is timed once, after
one untimed raw pass that brings the files into the page cache; figures are messages per second of
the same messages.
"""

from __future__ import annotations

from collections.abc import Callable
import gc
from pathlib import Path
import tempfile
import time
from typing import Any, TYPE_CHECKING

from poem_ros.bags.layout import topic_names, typestore
from poem_ros.bags.metadata import resolve_bag
from poem_ros.bags.reader import read_bag
from poem_ros.errors import BagError
from rosbags.highlevel import AnyReader

if TYPE_CHECKING:
    from poem_ros.bags.sections import ReadsBagSections

__all__ = ['bench_read', 'read_table']


def _rosbags_pass(paths: list[Path], topics: set[str], deserialise: bool,
                  paused: bool = False) -> int:
    """
    Iterate the layout topics' messages once (deserialising each); return how many.

    ``paused``: with the garbage collector paused, as poem's reader reads.
    """
    collecting = gc.isenabled()
    if paused:
        gc.disable()
    try:
        return _iterate(paths, topics, deserialise)
    finally:
        if collecting:
            gc.enable()


def _iterate(paths: list[Path], topics: set[str], deserialise: bool) -> int:
    """Iterate the layout topics' messages once (deserialising each); return how many."""
    with AnyReader(paths, default_typestore=typestore()) as reader:
        conns = [c for c in reader.connections if c.topic in topics]
        if not conns:
            return 0
        if not deserialise:
            return sum(1 for _ in reader.messages(connections=conns))
        n = 0
        for conn, _, raw in reader.messages(connections=conns):
            reader.deserialize(raw, conn.msgtype)
            n += 1
        return n


def _timed(run: Callable[[], Any]) -> tuple[Any, float]:
    """Return what ``run`` returns and the seconds it took."""
    start = time.perf_counter()
    out = run()
    return out, time.perf_counter() - start


def bench_read(bag: Path, cfg: ReadsBagSections) -> dict[str, Any]:
    """
    Time the three readers on one bag; return their seconds and messages per second.

    :raises BagError: the bag cannot be read, or holds none of the layout topics.
    """
    paths = resolve_bag(bag)[0]
    topics = set(topic_names(cfg).types())
    try:
        messages = _rosbags_pass(paths, topics, False)  # untimed: the page cache
    except Exception as exc:
        raise BagError(f'cannot read bag {bag}: {type(exc).__name__}: {exc}') from None
    if not messages:
        raise BagError(f'bag {bag} holds no message on the layout topics {sorted(topics)}')
    result: dict[str, Any] = {'bag': str(bag), 'messages': messages}
    with tempfile.TemporaryDirectory(prefix='poem-bench-read-') as cache:
        for name, run in (
                ('rosbags_raw', lambda: _rosbags_pass(paths, topics, False)),
                ('rosbags_raw_gc_paused', lambda: _rosbags_pass(paths, topics, False, True)),
                ('rosbags_deserialise', lambda: _rosbags_pass(paths, topics, True)),
                ('poem_read', lambda: read_bag(bag, cfg)),
                ('poem_read_and_cache', lambda: read_bag(bag, cfg, cache=Path(cache))),
                ('poem_cached', lambda: read_bag(bag, cfg, cache=Path(cache)))):
            out, seconds = _timed(run)
            seconds = max(round(seconds, 6), 1e-6)
            result[name] = {'seconds': seconds, 'messages_per_s': round(messages / seconds),
                            'transitions': len(out[0]) if isinstance(out, tuple) else None}
    result['poem_read_vs_raw'] = round(
        result['poem_read']['seconds'] / result['rosbags_raw_gc_paused']['seconds'], 2)
    return result


def read_table(result: dict[str, Any]) -> str:
    """Return the figures as a few aligned lines."""
    lines = [f"{result['bag']}: {result['messages']} messages on the layout topics"]
    for name, what in (('rosbags_raw', 'rosbags, iterate raw records'),
                       ('rosbags_raw_gc_paused', '  the same, garbage collector paused'),
                       ('rosbags_deserialise', 'rosbags, iterate and deserialise'),
                       ('poem_read', 'poem, read to transitions'),
                       ('poem_read_and_cache', '  the same, and write its cache'),
                       ('poem_cached', 'poem, from the cache (--cache)')):
        row = result[name]
        extra = f"  ({row['transitions']} transitions)" if row['transitions'] is not None else ''
        lines.append(f"  {what:<34} {row['seconds']:>9.3f} s {row['messages_per_s']:>10} msg/s"
                     f'{extra}')
    lines.append("  poem's read / rosbags' raw iteration (collector paused both):"
                 f" {result['poem_read_vs_raw']} x")
    return '\n'.join(lines)
