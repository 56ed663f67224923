"""
The Ray engine gives the local engine's results.

A sweep on Ray started here, and one on a separately started head (`ray start --head` on loopback)
reached through --address, as a cluster user runs it.
"""

from __future__ import annotations

import os
from pathlib import Path
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time

from hang_guard import HANG_S
import pytest
from sweep_helpers import ENV, make_sweep, poem, scores

pytestmark = pytest.mark.ray

pytest.importorskip('ray')


@pytest.fixture(scope='module')
def serial(tmp_path_factory):
    """Return the reference: the spec's trials one after another on the local engine."""
    root = tmp_path_factory.mktemp('engine')
    spec = make_sweep(root, variants='  k4: {mixture.components: [4]}\n', seeds='[0, 1]')
    proc = poem(root, 'sweep', spec, '--out', 'local', '--engine', 'local')
    assert proc.returncode == 0, proc.stderr
    return root, spec, scores(root / 'local')


def _same(a: dict, b: dict) -> None:
    assert set(a) == set(b)
    for key, value in a.items():
        assert isinstance(value, float), (key, value)
        assert abs(value - b[key]) <= 1e-6, key


def test_a_sweep_on_ray_started_here_equals_the_serial_one(serial) -> None:
    root, spec, reference = serial
    proc = poem(root, 'sweep', spec, '--out', 'ray', '--engine', 'ray', '--quiet')
    assert proc.returncode == 0, proc.stderr
    _same(scores(root / 'ray'), reference)
    assert '"engine": "ray"' in (root / 'ray' / 'compare.json').read_text()
    assert any((root / 'ray' / 'ray').glob('tune-*')), 'Ray Tune kept no experiment state'


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(('127.0.0.1', 0))
        return int(s.getsockname()[1])


def test_a_sweep_on_a_separately_started_head_through_address(serial) -> None:
    root, spec, reference = serial
    port = _free_port()
    temp = Path(
        tempfile.mkdtemp(prefix='ray-', dir='/tmp')
    )  # Ray's unix sockets need a short path (107 bytes)
    ray_cli = Path(sys.executable).with_name('ray')
    head = subprocess.Popen(
        [
            str(ray_cli),
            'start',
            '--head',
            '--block',
            '--node-ip-address=127.0.0.1',
            f'--port={port}',
            '--num-cpus=2',
            '--include-dashboard=false',
            '--disable-usage-stats',
            f'--temp-dir={temp}',
        ],
        env=ENV,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
        start_new_session=True,
    )
    try:
        deadline = time.monotonic() + HANG_S / 2
        while time.monotonic() < deadline and head.poll() is None:
            with socket.socket() as s:
                if s.connect_ex(('127.0.0.1', port)) == 0:
                    break
            time.sleep(0.5)
        assert head.poll() is None, head.stderr.read() if head.stderr else 'ray start failed'
        proc = poem(root, 'sweep', spec, '--out', 'cluster', '--address', f'127.0.0.1:{port}')
        assert proc.returncode == 0, proc.stderr
        assert 'ray: 2 CPUs on 1 node(s)' in proc.stderr
        _same(scores(root / 'cluster'), reference)
    finally:
        head.terminate()
        try:
            head.wait(timeout=120)
        except subprocess.TimeoutExpired:
            os.killpg(head.pid, signal.SIGKILL)  # the raylet and GCS with it
        shutil.rmtree(temp, ignore_errors=True)


def test_local_refuses_an_address(serial) -> None:
    root, spec, _ = serial
    proc = poem(
        root, 'sweep', spec, '--out', 'nowhere', '--engine', 'local', '--address', '127.0.0.1:1'
    )
    assert proc.returncode == 2 and 'needs --engine ray' in proc.stderr
