"""
Atomic file writes: a temporary file beside the target, renamed onto it only once complete.

A reader (a policy server, `poem evaluate`, a resumed fit) therefore sees the old file or the whole
new one, never half of one. The one helper every writer of the package uses.
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
import json
import os
from pathlib import Path
import tempfile
from typing import Any

__all__ = ['atomic_path', 'atomic_write_bytes', 'atomic_write_text', 'atomic_write_json']


@contextmanager
def atomic_path(path: str | Path, suffix: str = '') -> Iterator[Path]:
    """
    Yield a temporary path beside ``path`` to write to.

    It ends in ``suffix`` (for writers that insist on one); it is renamed onto ``path`` after an
    fsync when the block ends, removed when it raises.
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
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def atomic_write_bytes(path: str | Path, data: bytes) -> None:
    """Write bytes atomically."""
    with atomic_path(path) as tmp:
        tmp.write_bytes(data)


def atomic_write_text(path: str | Path, text: str) -> None:
    """Write text (UTF-8) atomically."""
    atomic_write_bytes(path, text.encode('utf-8'))


def atomic_write_json(path: str | Path, obj: Any) -> None:
    """Write an indented JSON document atomically (numpy scalars as floats)."""
    atomic_write_text(path, json.dumps(obj, indent=2, default=float))
