"""
Atomic file writes: a temporary file beside the target, renamed onto it only once complete.

A reader (a policy server, `poem evaluate`, a resumed fit) therefore sees the old file or the whole
new one, never half of one. The one helper every writer of the package uses.

A serialiser that writes to a file itself (torch's zip writer) is given memory instead
(:func:`atomic_write_from`): when the disk is full the write of those bytes fails with a plain
``OSError`` (ENOSPC) that names the cause, where torch's writer, failing inside native code, throws
again from its destructor and aborts the process.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from contextlib import contextmanager
import io
import json
import os
from pathlib import Path
import tempfile
from typing import Any, BinaryIO

__all__ = ['atomic_path', 'atomic_write_bytes', 'atomic_write_from', 'atomic_write_text',
           'atomic_write_json']


@contextmanager
def atomic_path(path: str | Path, suffix: str = '') -> Iterator[Path]:
    """
    Yield a temporary path beside ``path`` to write to.

    It ends in ``suffix`` (for writers that insist on one); it is renamed onto ``path`` after an
    fsync when the block ends, removed when it raises. An ``OSError`` that names no file (a write
    on a full disk) is raised again naming ``path``.
    """
    path = Path(path)
    fd, name = tempfile.mkstemp(dir=path.parent, prefix=f'.{path.name}.', suffix=f'.tmp{suffix}')
    os.close(fd)
    tmp = Path(name)
    try:
        yield tmp
        with open(tmp, 'rb') as fh:
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except OSError as exc:
        tmp.unlink(missing_ok=True)
        if exc.filename is None and exc.errno is not None:
            raise OSError(exc.errno, exc.strerror, str(path)) from exc
        raise
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def atomic_write_bytes(path: str | Path, data: bytes) -> None:
    """Write bytes atomically."""
    with atomic_path(path) as tmp:
        tmp.write_bytes(data)


def atomic_write_from(path: str | Path, dump: Callable[[BinaryIO], None]) -> None:
    """
    Serialise into memory with ``dump(buffer)``, then write the bytes atomically.

    Nothing reaches the disk before the serialiser has finished, and the only write that can fail
    on a full or read-only disk is Python's own: an ``OSError`` with its errno.
    """
    buf = io.BytesIO()
    dump(buf)
    atomic_write_bytes(path, buf.getvalue())


def atomic_write_text(path: str | Path, text: str) -> None:
    """Write text (UTF-8) atomically."""
    atomic_write_bytes(path, text.encode('utf-8'))


def atomic_write_json(path: str | Path, obj: Any) -> None:
    """Write an indented JSON document atomically (numpy scalars as floats)."""
    atomic_write_text(path, json.dumps(obj, indent=2, default=float))
