"""A tiny poem_ros written under a temporary folder: what the house and walk tests read."""

from __future__ import annotations

from pathlib import Path


def write_package(root: Path, files: dict[str, str]) -> Path:
    """Write a tiny poem_ros under ``root`` from {path relative to poem_ros/: source}."""
    for rel, text in files.items():
        path = root / 'poem_ros' / rel
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(text)
    return root
