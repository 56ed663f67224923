"""Node executables as child processes: what ``poem demo``, ``poem bench ros`` and the tests run
instead of ros2 launch (which PyPI does not have).

Each node runs as ``python -m poem_ros.nodes.<name> --ros-args --params-file F [-r __node:=N]``
with this interpreter, so it works from a venv and from a colcon install alike; discovery stays on
this host. Output goes to ``<log_dir>/<name>.log``.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

__all__ = ['NODES', 'NodeProcess', 'ros_env', 'start_node', 'stop_all']

NODES = ('sim', 'behaviour', 'recorder', 'learner', 'policy_server')


def ros_env(domain_id: int | None = None) -> dict[str, str]:
    """This environment with ROS discovery kept on localhost and a domain id (given, inherited or
    derived from the pid)."""
    env = dict(os.environ)
    env['ROS_AUTOMATIC_DISCOVERY_RANGE'] = env.get('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    if domain_id is not None:
        env['ROS_DOMAIN_ID'] = str(domain_id)
    else:
        env.setdefault('ROS_DOMAIN_ID', str(30 + os.getpid() % 60))
    env['PYTHONUNBUFFERED'] = '1'
    return env


@dataclass
class NodeProcess:
    """A running node executable and its log file."""

    name: str
    popen: subprocess.Popen
    log: Path
    started: float = field(default_factory=time.monotonic)

    def running(self) -> bool:
        """Whether it has not exited yet."""
        return self.popen.poll() is None

    def wait(self, timeout: float) -> int | None:
        """Exit status after at most ``timeout`` seconds, None if still running."""
        try:
            return self.popen.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            return None

    def stop(self, sig: int = signal.SIGINT, timeout: float = 20.0) -> int:
        """Send a signal and wait; kill it if it does not exit in time. Returns the exit status."""
        if self.running():
            self.popen.send_signal(sig)
            if self.wait(timeout) is None:
                self.popen.kill()
                self.popen.wait()
        return int(self.popen.returncode)

    def tail(self, lines: int = 20) -> str:
        """The last lines of its log."""
        try:
            return '\n'.join(self.log.read_text(errors='replace').splitlines()[-lines:])
        except OSError:
            return ''


def start_node(executable: str, params_file: Path, log_dir: Path, name: str | None = None,
               extra_args: list[str] | None = None, env: dict[str, str] | None = None) -> NodeProcess:
    """Start one node executable with a parameter file (and ``-r __node:=name`` when given)."""
    if executable not in NODES:
        raise ValueError(f'unknown node {executable!r}; nodes are {", ".join(NODES)}')
    name = name or executable
    log_dir.mkdir(parents=True, exist_ok=True)
    log = log_dir / f'{name}.log'
    args = [sys.executable, '-m', f'poem_ros.nodes.{executable}', '--ros-args', '--params-file', str(params_file)]
    if name != executable:
        args += ['-r', f'__node:={name}']
    args += extra_args or []
    with open(log, 'wb') as fh:
        popen = subprocess.Popen(args, stdout=fh, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                                 env=env or ros_env())
    return NodeProcess(name, popen, log)


def stop_all(procs: list[NodeProcess], sig: int = signal.SIGINT, timeout: float = 20.0) -> dict[str, int]:
    """Stop every process (in order) and return their exit statuses by name."""
    return {p.name: p.stop(sig, timeout) for p in procs}
