"""
Node executables as child processes.

What ``poem demo``, ``poem bench ros`` and the tests run instead of ros2 launch (which PyPI does
not have).

Each node runs as ``python -m poem_ros.nodes.<name> --ros-args --params-file F [-r __node:=N]``
with this interpreter, so it works from a venv and from a colcon install alike; discovery stays on
this host. Output goes to ``<log_dir>/<name>.log``. Stopping a node is never a kill while it still
works: after the signal it is waited for as long as its log or the files it writes (``writes``)
keep growing or it keeps using CPU time (ten times the patience at most).
"""

from __future__ import annotations

from dataclasses import dataclass, field
import os
from pathlib import Path
import signal
import subprocess
import sys
import time

__all__ = ['NODES', 'NodeProcess', 'cpu_seconds', 'ros_env', 'start_node', 'stop_all']

NODES = ('sim', 'behaviour', 'recorder', 'learner', 'policy_server')

_STATES = {'R': 'running', 'S': 'sleeping', 'D': 'waiting on the disk', 'T': 'stopped',
           't': 'stopped by a tracer', 'Z': 'a zombie'}


def cpu_seconds(pid: int) -> tuple[float, str] | None:
    """
    Return the CPU time (user + system, in seconds) a process has used and its state in words.

    From ``/proc/PID/stat``; None where that cannot be read (the process is gone, or no /proc).
    """
    try:
        text = Path(f'/proc/{pid}/stat').read_text()
    except OSError:
        return None
    fields = text[text.rindex(')') + 2:].split()  # after "pid (comm) ": state is field 3
    ticks = int(fields[11]) + int(fields[12])  # utime, stime: fields 14 and 15
    return ticks / os.sysconf('SC_CLK_TCK'), _STATES.get(fields[0], fields[0])


def ros_env(domain_id: int | None = None) -> dict[str, str]:
    """
    Return this environment with ROS discovery kept on localhost and a domain id.

    given, inherited or derived from the pid.
    """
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
    writes: tuple[Path, ...] = ()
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

    def written(self) -> int:
        """Bytes in its log and under the paths it writes: what grows while it works."""
        files = (
            [self.log]
            + [f for p in self.writes for f in (p.rglob('*') if p.is_dir() else [p])]
        )
        total = 0
        for f in files:
            try:
                total += f.stat().st_size
            except OSError:
                continue
        return total

    def progress(self) -> tuple[int, float]:
        """Return what moves while it works: the bytes it wrote and the CPU seconds it used."""
        cpu = cpu_seconds(self.popen.pid)
        return self.written(), cpu[0] if cpu is not None else 0.0

    def stop(self, sig: int = signal.SIGINT, timeout: float = 20.0) -> int:
        """
        Send a signal and wait.

        Kill it only once it has neither written nor used CPU time for ``timeout`` seconds (a
        starved node closing its bag is slow, not stuck), or after ten times ``timeout`` in all.
        Returns the exit status.
        """
        if self.running():
            self.popen.send_signal(sig)
            seen, deadline = self.progress(), time.monotonic() + 10 * timeout
            while self.wait(timeout) is None:
                now = self.progress()
                if now == seen or time.monotonic() > deadline:
                    self.popen.kill()
                    self.popen.wait()
                    break
                seen = now
        return int(self.popen.returncode)

    def tail(self, lines: int = 20) -> str:
        """Return the last lines of its log."""
        try:
            return '\n'.join(self.log.read_text(errors='replace').splitlines()[-lines:])
        except OSError:
            return ''


def start_node(executable: str, params_file: Path, log_dir: Path, name: str | None = None,
               extra_args: list[str] | None = None, env: dict[str, str] | None = None,
               writes: tuple[Path, ...] = ()) -> NodeProcess:
    """
    Start one node executable with a parameter file (and ``-r __node:=name`` when given).

    ``writes`` are the paths whose growth shows it is still working when it is stopped.
    """
    if executable not in NODES:
        raise ValueError(f'unknown node {executable!r}; nodes are {", ".join(NODES)}')
    name = name or executable
    log_dir.mkdir(parents=True, exist_ok=True)
    log = log_dir / f'{name}.log'
    args = [
        sys.executable,
        '-m',
        f'poem_ros.nodes.{executable}',
        '--ros-args',
        '--params-file',
        str(params_file),
    ]
    if name != executable:
        args += ['-r', f'__node:={name}']
    args += extra_args or []
    with open(log, 'wb') as fh:
        popen = subprocess.Popen(
            args,
            stdout=fh,
            stderr=subprocess.STDOUT,
            stdin=subprocess.DEVNULL,
            env=env or ros_env(),
        )
    return NodeProcess(name, popen, log, tuple(writes))


def stop_all(
    procs: list[NodeProcess], sig: int = signal.SIGINT, timeout: float = 20.0
) -> dict[str, int]:
    """Stop every process (in order) and return their exit statuses by name."""
    return {p.name: p.stop(sig, timeout) for p in procs}
