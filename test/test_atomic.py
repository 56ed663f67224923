"""The one atomic-write helper: the target is the old file or the whole new one, never a half."""

from __future__ import annotations

from pathlib import Path

from poem_ros.atomic import atomic_path, atomic_write_json, atomic_write_text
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
