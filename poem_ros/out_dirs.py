"""
Output folders a command owns: it writes only into a folder it made, or an empty one.

``poem deploy-check --out`` and ``poem bench fuzz --out`` write fixed names (a server's parameter
file, its logs, the fuzzer's ``base``, ``special`` and ``case_*`` folders, which the fuzzer
replaces whole). :func:`claim_out` lets them write only where nothing of anyone else's can be
lost: a new or empty folder, which it marks as the command's, or one it marked before.
"""

from __future__ import annotations

from pathlib import Path

from poem_ros.errors import UsageError

__all__ = ['claim_out']


def claim_out(path: Path, owner: str) -> Path:
    """
    Return ``path`` as ``owner``'s output folder, made and marked; UsageError in one line if not.

    Refused: a path that exists and is not a folder, or a non-empty folder without the mark
    ``.poem-<owner>`` (files this command did not write, which it might overwrite or delete).
    """
    path = Path(path)
    marker = path / f'.poem-{owner}'
    try:
        if path.exists() and not path.is_dir():
            raise UsageError(f'--out {path} exists and is not a folder: choose a new or empty'
                             ' folder')
        if path.is_dir() and any(path.iterdir()) and not marker.is_file():
            raise UsageError(f'--out {path} holds files `poem {owner}` did not write (it would'
                             ' replace some of them): choose a new or empty folder')
        path.mkdir(parents=True, exist_ok=True)
        marker.touch()
    except OSError as exc:
        raise UsageError(f'--out {path}: {exc.strerror or exc}') from None
    return path
