"""
`poem ARGS` run in this process: ``main(argv)`` with its exit status, stdout and stderr.

What a subprocess adds (the console script, a fresh interpreter, a closed pipe) is tested by a few
tests of its own; the rest call the entry point here, without an interpreter and torch to start
per command. Warnings logged during the command reach its stderr as the console script prints
them (``poem: warning: …``); a command past its deadline raises TimeoutError.
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager, redirect_stderr, redirect_stdout
import io
import logging
import os
from pathlib import Path
import signal
import subprocess

from hang_guard import HANG_S
from poem_ros.cli.main import main

__all__ = ['poem_here']


@contextmanager
def _deadline(seconds: float) -> Iterator[None]:
    """Raise TimeoutError in this (main) thread after ``seconds``."""
    def fire(signum: int, frame: object) -> None:
        raise TimeoutError(f'poem still running after {seconds:g} s')
    previous = signal.signal(signal.SIGALRM, fire)
    signal.setitimer(signal.ITIMER_REAL, seconds)
    try:
        yield
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, previous)


@contextmanager
def _in(cwd: Path) -> Iterator[None]:
    """Run the block with ``cwd`` as the working directory."""
    before = os.getcwd()
    os.chdir(cwd)
    try:
        yield
    finally:
        os.chdir(before)


def poem_here(cwd: Path, *args: object,
              deadline: float = HANG_S) -> subprocess.CompletedProcess[str]:
    """Run `poem ARGS` in this process in ``cwd``; the result as subprocess.run would give it."""
    argv = [str(a) for a in args]
    out, err = io.StringIO(), io.StringIO()
    handler = logging.StreamHandler(err)
    handler.setFormatter(logging.Formatter('poem: warning: %(message)s'))
    handler.setLevel(logging.WARNING)
    root = logging.getLogger()
    root.addHandler(handler)
    try:
        with _in(cwd), _deadline(deadline), redirect_stdout(out), redirect_stderr(err):
            try:
                code = main(argv)
            except SystemExit as exc:  # argparse: --help, or a usage line
                code = exc.code if isinstance(exc.code, int) else int(exc.code is not None)
    finally:
        root.removeHandler(handler)
    return subprocess.CompletedProcess(['poem', *argv], code, out.getvalue(), err.getvalue())
