"""
Reading a file that came from somewhere untrusted: a regular file, bounded, checked where it is.

A FIFO blocks the first read until a writer comes (forever, for a hostile path), ``/dev/zero``
never ends and a symlink can point anywhere. :func:`read_regular` opens without blocking, checks
the open descriptor (what it is, how large, and optionally that it really lies inside a trusted
root) and reads from that same descriptor, so a file swapped between the check and the read cannot
be the one read. Bag readers and the policy server's run reader both use it, each with its own
error.
"""

from __future__ import annotations

import os
from pathlib import Path
import stat

from poem_ros.errors import PoemError

__all__ = ['kind_of', 'read_regular', 'real_path']

_KINDS = ((stat.S_ISDIR, 'a directory'), (stat.S_ISFIFO, 'a FIFO (named pipe)'),
          (stat.S_ISCHR, 'a character device'), (stat.S_ISBLK, 'a block device'),
          (stat.S_ISSOCK, 'a socket'))


def kind_of(mode: int) -> str:
    """Return what a file of this ``st_mode`` is, in words ('a FIFO (named pipe)' ...)."""
    return next((name for test, name in _KINDS if test(mode)), 'not a regular file')


def real_path(fd: int, path: Path) -> Path:
    """Return where an open file really is (Linux: /proc/self/fd; elsewhere the resolved path)."""
    proc = Path(f'/proc/self/fd/{fd}')
    return Path(os.readlink(proc)) if proc.is_symlink() else path.resolve()


def _check_open(fd: int, path: Path, limit: int | None, root: Path | None,
                error: type[PoemError]) -> None:
    """Raise ``error`` unless the open ``fd`` is a regular file within ``limit`` in ``root``."""
    if root is not None:
        real = real_path(fd, path)
        if not real.is_relative_to(Path(root).resolve()):
            raise error(f'{path} is really {real}, outside {root}: refused without reading it')
    st = os.fstat(fd)
    if not stat.S_ISREG(st.st_mode):
        raise error(f'{path} is {kind_of(st.st_mode)}, not a regular file: refused without'
                    ' reading it (a FIFO or a device may block or never end)')
    if limit is not None and st.st_size > limit:
        raise error(f'{path} holds {st.st_size} bytes, more than the {limit} it may have')


def read_regular(path: Path, limit: int | None = None, root: Path | None = None,
                 error: type[PoemError] = PoemError) -> bytes:
    """
    Return the bytes of ``path`` if it is a regular file of at most ``limit`` bytes.

    With ``root``, only if its real place (symlinks followed) lies inside ``root``. Anything else
    raises ``error`` in one line, without reading.
    """
    try:
        fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK | getattr(os, 'O_CLOEXEC', 0))
    except FileNotFoundError:
        raise error(f'not found: {path}') from None
    except OSError as exc:
        raise error(f'cannot read {path}: {exc.strerror or exc}') from None
    try:
        _check_open(fd, Path(path), limit, root, error)
        with os.fdopen(os.dup(fd), 'rb') as f:
            data = f.read() if limit is None else f.read(limit + 1)
    except OSError as exc:
        raise error(f'cannot read {path}: {exc.strerror or exc}') from None
    finally:
        os.close(fd)
    if limit is not None and len(data) > limit:
        raise error(f'{path} holds more than the {limit} bytes it may have')
    return data
