"""
How long a test waits on a command before calling it hung; a child run that leaves nothing behind.

A hang guard, not a speed limit: beside two busy loops (`scripts/test.sh --busy`) a sweep on Ray
that takes 30 s on an idle machine has taken over 7 minutes, so the guard is far above any
command's time on a 10× slower machine and stops only a command that never ends.
"""

from __future__ import annotations

import os
from pathlib import Path
import signal
import subprocess

__all__ = ['HANG_S', 'run_child']

HANG_S = 1200.0


def run_child(argv: list[str], cwd: Path, env: dict[str, str],
              timeout: float = HANG_S) -> subprocess.CompletedProcess[str]:
    """
    Run ``argv`` in its own process group and capture its output, as subprocess.run would.

    Past ``timeout`` the whole group is killed (Ray's agents outlive a killed driver otherwise)
    and subprocess.TimeoutExpired raised with what the command had printed.
    """
    proc = subprocess.Popen(argv, cwd=cwd, env=env, stdin=subprocess.DEVNULL,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            start_new_session=True)
    try:
        out, err = proc.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        out, err = proc.communicate()
        raise subprocess.TimeoutExpired(argv, timeout, output=out, stderr=err) from None
    return subprocess.CompletedProcess(argv, proc.returncode, out, err)
