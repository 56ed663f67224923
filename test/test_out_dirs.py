"""Output folders a command owns: new, empty, or marked as its own; anything else one line."""

from __future__ import annotations

from pathlib import Path

from poem_ros.errors import UsageError
from poem_ros.out_dirs import claim_out
import pytest


def test_a_new_an_empty_and_an_own_folder_are_claimed(tmp_path: Path) -> None:
    assert claim_out(tmp_path / 'new' / 'deep', 'x') == tmp_path / 'new' / 'deep'
    (tmp_path / 'empty').mkdir()
    claim_out(tmp_path / 'empty', 'x')
    (tmp_path / 'empty' / 'written').write_text('by x')
    claim_out(tmp_path / 'empty', 'x')  # its own mark: x may write there again
    assert (tmp_path / 'empty' / '.poem-x').is_file()


def test_a_file_or_someone_elses_folder_is_refused_untouched(tmp_path: Path) -> None:
    (tmp_path / 'file').write_text('mine')
    with pytest.raises(UsageError, match='exists and is not a folder'):
        claim_out(tmp_path / 'file', 'x')
    theirs = tmp_path / 'theirs'
    theirs.mkdir()
    (theirs / 'policy_server.yaml').write_text('my robot')
    with pytest.raises(UsageError, match='holds files `poem x` did not write'):
        claim_out(theirs, 'x')
    with pytest.raises(UsageError, match='did not write'):
        claim_out(theirs, 'y')  # another command's mark is not this one's
    assert sorted(p.name for p in theirs.iterdir()) == ['policy_server.yaml']
    assert (theirs / 'policy_server.yaml').read_text() == 'my robot'
