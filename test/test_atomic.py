"""The one atomic-write helper: the target is the old file or the whole new one, never a half."""

from __future__ import annotations

import errno
import os
from pathlib import Path

from poem_ros.atomic import atomic_path, atomic_write_from, atomic_write_json, atomic_write_text
import pytest


def test_a_write_replaces_the_file_and_leaves_no_temporary(tmp_path: Path) -> None:
    target = tmp_path / 'summary.json'
    target.write_text('old')
    atomic_write_json(target, {'j_hat': 1.5})
    assert target.read_text().strip().startswith('{') and list(tmp_path.iterdir()) == [target]


def test_a_failed_write_keeps_the_old_file_and_removes_the_temporary(tmp_path: Path) -> None:
    target = tmp_path / 'actor.pt2'
    atomic_write_text(target, 'good')
    with pytest.raises(RuntimeError):
        with atomic_path(target, suffix='.pt2') as tmp:
            tmp.write_text('half')
            raise RuntimeError('disk full')
    assert target.read_text() == 'good' and list(tmp_path.iterdir()) == [target]


def test_a_serialiser_writes_to_memory_and_only_whole_bytes_reach_the_file(tmp_path: Path) -> None:
    target = tmp_path / 'actor.pt2'
    atomic_write_from(target, lambda buf: buf.write(b'whole'))
    assert target.read_bytes() == b'whole'

    def half(buf) -> None:
        buf.write(b'half')
        assert list(tmp_path.iterdir()) == [target]  # nothing written beside it yet
        raise RuntimeError('serialiser failed')

    with pytest.raises(RuntimeError, match='serialiser failed'):
        atomic_write_from(target, half)
    assert target.read_bytes() == b'whole' and list(tmp_path.iterdir()) == [target]


def test_a_full_disk_is_a_plain_os_error_and_keeps_the_old_file(
    tmp_path: Path, monkeypatch
) -> None:
    target = tmp_path / 'actor.pt2'
    atomic_write_text(target, 'good')

    def full(self: Path, data: bytes) -> int:
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    monkeypatch.setattr(Path, 'write_bytes', full)
    with pytest.raises(OSError) as caught:
        atomic_write_from(target, lambda buf: buf.write(b'new'))
    assert caught.value.errno == errno.ENOSPC and caught.value.filename == str(target)
    monkeypatch.undo()
    assert target.read_text() == 'good' and list(tmp_path.iterdir()) == [target]
