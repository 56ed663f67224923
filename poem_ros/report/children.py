"""Child Python processes for measurements that must own their wall time and peak memory."""

from __future__ import annotations

import os
import subprocess
import sys

__all__ = ['last_error_line', 'run_module']


def run_module(module: str, args: list[str], threads: int) -> subprocess.CompletedProcess[str]:
    """``python -m module args`` with torch/OpenMP capped at ``threads`` (keep children × threads within the cores)."""
    env = {**os.environ, 'OMP_NUM_THREADS': str(threads), 'MKL_NUM_THREADS': str(threads)}
    return subprocess.run([sys.executable, '-m', module, *args], capture_output=True, text=True, env=env, check=False)


def last_error_line(proc: subprocess.CompletedProcess[str]) -> str:
    """The child's last non-empty stderr line (its one-line error), or its exit status."""
    lines = [ln for ln in proc.stderr.splitlines() if ln.strip()]
    return lines[-1] if lines else f'exit status {proc.returncode}'
