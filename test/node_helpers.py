"""Helpers for node tests (importable as `node_helpers`): parameters from a config tree, actor files."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import torch

from poem_ros.settings import flatten


def params(tree: dict[str, Any]) -> list[Any]:
    """ROS parameter overrides (dotted config keys) from a nested config tree."""
    from rclpy.parameter import Parameter
    return [Parameter(k, value=v) for k, v in flatten(tree).items()]


def linear_pendulum_actor(path: Path, gain: list[float], limit: float = 2.0) -> Path:
    """Export u = limit·tanh(K s / limit) for the pendulum as actor.pt2."""
    from poem_ros.core.policies import LinearActor, export_actor
    actor = LinearActor(2, 1, 'full', torch.tensor([gain], dtype=torch.float64), torch.tensor([limit]))
    export_actor(actor, 2, path)
    return path
