"""The package passes ament_pep257 (pydocstyle, ament's conventions) as ``colcon test`` runs it."""

from pathlib import Path

from ament_pep257.main import main
import pytest

ROOT = Path(__file__).resolve().parents[1]
LINTED = ('poem_ros', 'test', 'launch', 'setup.py')


@pytest.mark.linter
@pytest.mark.pep257
def test_pep257() -> None:
    rc = main(argv=[str(ROOT / p) for p in LINTED])
    assert rc == 0, 'docstring style errors: see the report above'
