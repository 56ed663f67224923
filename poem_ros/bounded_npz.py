"""
The one reader of the .npz files a run holds: every header checked before a byte of data is read.

A run's ``gate_states.npz`` and ``support.npz`` reach the policy server, ``poem deploy-check`` and
the shadow check from a directory someone else may write, so they are untrusted input. An .npz is
a zip of .npy members; :func:`read_npz` refuses, before it allocates anything sized by the file:

- a zip that is not one (garbage after the magic), encrypted members, a compression other than
  stored or deflate, members other than the expected names;
- a member whose declared size exceeds what its dtype and entry cap need, or whose declared size
  is more than :data:`MAX_RATIO` times its compressed size (a deflate bomb);
- an .npy header of another dtype than expected (object dtypes among them: nothing is ever
  unpickled), more than the entry cap, or a member cut short.

Every refusal is one line of the caller's :class:`~poem_ros.errors.PoemError` kind naming the file.
"""

from __future__ import annotations

from collections.abc import Mapping
import io
import math
from typing import Any, BinaryIO
import zipfile

import numpy as np
from poem_ros.errors import PoemError, RunError

__all__ = ['MAX_RATIO', 'HEADER_BYTES', 'read_npz']

MAX_RATIO = 64
"""The largest declared size of a member per byte of its compressed size (float data: about 1)."""
HEADER_BYTES = 4096
"""Room for an .npy member's magic and header beyond its data."""


def _header(fp: BinaryIO) -> tuple[tuple[int, ...], bool, np.dtype]:
    """Return an .npy member's (shape, fortran order, dtype) from its header (versions 1, 2)."""
    version = np.lib.format.read_magic(fp)
    if version == (1, 0):
        return np.lib.format.read_array_header_1_0(fp)
    if version == (2, 0):
        return np.lib.format.read_array_header_2_0(fp)
    raise ValueError(f'.npy format version {version} is not read')


def _check_member(info: zipfile.ZipInfo, where: str, cap_bytes: int,
                  error: type[PoemError]) -> None:
    """Refuse a zip member that is encrypted, oddly compressed, too large or a bomb."""
    if info.flag_bits & 0x1:
        raise error(f'{where}: {info.filename[:80]} is encrypted')
    if info.compress_type not in (zipfile.ZIP_STORED, zipfile.ZIP_DEFLATED):
        raise error(f'{where}: {info.filename[:80]} uses compression {info.compress_type}'
                    ' (only stored or deflate are read)')
    if info.file_size > cap_bytes:
        raise error(f'{where}: {info.filename[:80]} declares {info.file_size} bytes (more than'
                    f' the {cap_bytes} its arrays may take)')
    if info.file_size > MAX_RATIO * max(info.compress_size, 1) + HEADER_BYTES:
        raise error(f'{where}: {info.filename[:80]} expands {info.compress_size} bytes to'
                    f' {info.file_size} (more than {MAX_RATIO}×: a compression bomb)')


def _array(fp: BinaryIO, key: str, want: np.dtype, cap: int, where: str,
           error: type[PoemError]) -> np.ndarray:
    """Return one member's array, its header checked against ``want`` and ``cap`` first."""
    shape, fortran, dtype = _header(fp)
    count = math.prod(shape)
    if dtype != want or count > cap:
        raise error(f'{where}: {key} is {dtype} of shape {shape} (need {want}, at most {cap}'
                    ' entries)')
    raw = fp.read(count * dtype.itemsize)
    if len(raw) != count * dtype.itemsize:
        raise error(f'{where}: {key} is cut short')
    return np.frombuffer(raw, dtype=dtype).reshape(shape, order='F' if fortran else 'C')


def read_npz(data: bytes, where: str, arrays: Mapping[str, Any], cap: int,
             error: type[PoemError] = RunError) -> dict[str, np.ndarray]:
    """
    Return the arrays of an .npz's bytes: exactly the names of ``arrays``, each of its dtype.

    ``cap``: the most entries any one array may hold. Headers (the zip's and each .npy's) are
    checked before data is read, so a hostile file cannot make this allocate more than about
    ``cap`` entries per array; ``error`` (a PoemError kind) names ``where`` on any refusal.
    """
    want = {f'{k}.npy': (k, np.dtype(t)) for k, t in arrays.items()}
    cap_bytes = cap * max(d.itemsize for _, d in want.values()) + HEADER_BYTES
    out: dict[str, np.ndarray] = {}
    try:
        with zipfile.ZipFile(io.BytesIO(data)) as z:
            infos = z.infolist()
            names = sorted(i.filename for i in infos)
            if names != sorted(want):
                raise error(f'{where} holds {[n[:40] for n in names[:10]]}, not the arrays'
                            f' {sorted(arrays)}')
            for info in infos:
                _check_member(info, where, cap_bytes, error)
            for info in infos:
                key, dtype = want[info.filename]
                with z.open(info) as fp:
                    out[key] = _array(fp, key, dtype, cap, where, error)
    except PoemError:
        raise
    except (zipfile.BadZipFile, zipfile.LargeZipFile, ValueError, OSError, EOFError, KeyError,
            NotImplementedError, RuntimeError) as exc:
        raise error(f'{where} cannot be read: {" ".join(str(exc).split())[:200]}') from None
    return out
