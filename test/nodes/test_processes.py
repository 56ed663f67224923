"""Stopping a node: waited for while it works (writes or uses CPU), killed once it stalls."""

from __future__ import annotations

from pathlib import Path
import subprocess
import sys
import time

from poem_ros.nodes.processes import NodeProcess

BUSY_THEN_EXIT = (
    'import signal, sys, time\n'
    'signal.signal(signal.SIGINT, signal.SIG_IGN)\n'
    'print("ready", flush=True)\n'
    't = time.process_time()\n'
    'while time.process_time() - t < {cpu}: pass\n'
    'sys.exit(0)\n'
)
STUCK = ('import signal, time\nsignal.signal(signal.SIGINT, signal.SIG_IGN)\n'
         'print("ready", flush=True)\ntime.sleep(60)\n')


def _start(tmp_path: Path, code: str) -> NodeProcess:
    """Return a child that ignores SIGINT, once it says it is ready."""
    log = tmp_path / 'child.log'
    popen = subprocess.Popen([sys.executable, '-c', code], stdout=subprocess.PIPE, text=True)
    assert popen.stdout.readline().strip() == 'ready'
    log.write_text('')
    return NodeProcess('child', popen, log)


def test_a_node_still_using_cpu_after_the_signal_is_waited_for(tmp_path: Path) -> None:
    child = _start(tmp_path, BUSY_THEN_EXIT.format(cpu=4.0))
    assert child.stop(timeout=2.0) == 0  # writes nothing for 4 s of CPU, but works


def test_a_stalled_node_is_killed_after_the_patience(tmp_path: Path) -> None:
    child = _start(tmp_path, STUCK)
    t0 = time.monotonic()
    assert child.stop(timeout=1.0) == -9 and time.monotonic() - t0 < 10.0
