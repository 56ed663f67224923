"""Node-test fixtures."""

from __future__ import annotations

from pathlib import Path

from node_helpers import linear_pendulum_run
import pytest


@pytest.fixture
def actor_file(tmp_path: Path) -> Path:
    """Return a valid pendulum actor.pt2 (gain [-1, -0.5])."""
    return linear_pendulum_run(tmp_path / 'run_actor', [-1.0, -0.5]) / 'actor.pt2'
