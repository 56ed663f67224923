"""The package passes ament_flake8 with ament's own configuration, as ``colcon test`` runs it."""

from pathlib import Path

from ament_flake8.main import main_with_errors
import pytest

ROOT = Path(__file__).resolve().parents[1]
LINTED = ('poem_ros', 'test', 'launch', 'setup.py')


@pytest.mark.flake8
@pytest.mark.linter
def test_flake8() -> None:
    rc, errors = main_with_errors(argv=[str(ROOT / p) for p in LINTED])
    assert rc == 0, f'{len(errors)} code style error(s):\n' + '\n'.join(errors)
