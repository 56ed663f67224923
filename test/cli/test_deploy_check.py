"""
`poem deploy-check` and `poem bench fuzz` write only what they own, and fail at once.

A run without actor.onnx on the onnxruntime backend is one line before any server starts (it was a
120 s wait and a traceback); ``--out`` on a file or on a folder of someone else's is one line and
nothing in it changes.
"""

from __future__ import annotations

from pathlib import Path

from node_helpers import deployable_pendulum_run, linear_pendulum_run, seal
from poem_ros.atomic import atomic_write_text
from poem_ros.cli.main import main
from poem_ros.schema import dump_config
from poem_ros.settings import load_setup


def _error(capsys, argv: list[str]) -> str:
    """Run poem with ``argv``; return its one error line (status 2)."""
    assert main(argv) == 2
    lines = [x for x in capsys.readouterr().err.splitlines() if x.strip()]
    assert len(lines) == 1 and lines[0].startswith('poem: error: '), lines
    return lines[0]


def test_a_run_without_actor_onnx_is_one_line_at_once(tmp_path: Path, capsys) -> None:
    run = linear_pendulum_run(tmp_path / 'run', [-1.0, -0.5], onnx=False)
    atomic_write_text(run / 'config.yaml', dump_config(load_setup(None)))
    seal(run)
    line = _error(capsys, ['deploy-check', str(run), str(tmp_path / 'no-bag'), '--backend',
                           'onnxruntime'])
    assert 'has no actor.onnx' in line and 'refit it, or use --backend torch' in line


def test_out_on_a_file_or_a_users_folder_is_refused_untouched(tmp_path: Path, capsys) -> None:
    run = deployable_pendulum_run(tmp_path / 'run', [-1.0, -0.5])
    (tmp_path / 'file').write_text('mine')
    line = _error(capsys, ['deploy-check', str(run), str(tmp_path / 'bag'), '--out',
                           str(tmp_path / 'file')])
    assert 'exists and is not a folder' in line
    robot = tmp_path / 'robot'
    robot.mkdir()
    (robot / 'policy_server.yaml').write_text('my robot')
    line = _error(capsys, ['deploy-check', str(run), str(tmp_path / 'bag'), '--out', str(robot)])
    assert 'did not write' in line
    assert (robot / 'policy_server.yaml').read_text() == 'my robot'
    assert (tmp_path / 'file').read_text() == 'mine'


def test_bench_fuzz_leaves_a_folder_it_did_not_write(tmp_path: Path, capsys) -> None:
    work = tmp_path / 'work'
    (work / 'case_00000').mkdir(parents=True)
    (work / 'case_00000' / 'notes.txt').write_text('mine')
    (work / 'base').mkdir()
    line = _error(capsys, ['bench', 'fuzz', '--cases', '1', '--out', str(work)])
    assert 'did not write' in line
    assert (work / 'case_00000' / 'notes.txt').read_text() == 'mine'
