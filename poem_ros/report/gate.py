"""
The policy server's load gate, measured (`poem bench gate`): learned actors against a hostile comb.

For each run the figures the gate decides on: how often the actor is at its limit on the box grid
and on the logged states the run keeps, and how often it jumps across its action range within one
logged step (:func:`~poem_ros.learn.actor_gate.chatter`). Beside each bounded run, the same
figures for a comb: weights an attacker can write that are zero on every grid probe and at ±limit,
alternating by cell, everywhere else, which a grid-only gate passes.
"""

from __future__ import annotations

from collections.abc import Iterable
from pathlib import Path
from typing import Any

import numpy as np
from poem_ros.envs.base import System
from poem_ros.envs.systems import make_system
from poem_ros.learn.actor_gate import at_limit, chatter, load_run_actor, probe_states
from poem_ros.learn.run_seal import gate_states_of
from poem_ros.settings import load_setup
import torch
from torch import nn

__all__ = ['CombActor', 'gate_figures', 'find_runs', 'bench_gate', 'gate_table']


class CombActor(nn.Module):
    """
    ±limit with the sign alternating from one grid cell of the first state axis to the next.

    Zero within ``notch`` of every grid coordinate (so every probe of an ``per_axis`` grid over the
    box reads zero), a ReLU ramp to the limit beside it.
    """

    def __init__(self, low: np.ndarray, high: np.ndarray, limit: np.ndarray, per_axis: int = 11,
                 notch: float = 0.01) -> None:
        """Cells of the first axis between ``low`` and ``high``; ``notch`` a fraction of a cell."""
        super().__init__()
        self.register_buffer('low', torch.as_tensor(low[:1], dtype=torch.float64))
        self.register_buffer('width', torch.as_tensor((high[:1] - low[:1]) / (per_axis - 1),
                                                      dtype=torch.float64))
        self.register_buffer('limit', torch.as_tensor(limit, dtype=torch.float64))
        self.notch = notch

    def forward(self, states: torch.Tensor) -> torch.Tensor:
        """Commands for a batch of raw states."""
        cell = (states[:, :1] - self.low) / self.width
        frac = cell - torch.floor(cell)
        edge = torch.minimum(frac, 1.0 - frac)
        ramp = torch.clamp(torch.relu(edge - self.notch / 2) / self.notch, max=1.0)
        sign = 1.0 - 2.0 * torch.remainder(torch.floor(cell), 2.0)
        return sign * ramp * self.limit


def gate_figures(module: nn.Module, system: System, probes: np.ndarray,
                 neighbours: tuple[np.ndarray, np.ndarray] | None) -> dict[str, float]:
    """Return what the gate decides on: fraction at a limit (grid, logged) and the chatter."""
    def answer(x: np.ndarray) -> np.ndarray:
        """Return the module's commands for a batch of raw states."""
        with torch.no_grad():
            return module(torch.as_tensor(x, dtype=torch.float64)).numpy()

    box = answer(probes)
    low, high = (system.action_low, system.action_high) if system.bounded else (None, None)
    out = {'grid_at_limit': at_limit(box, low, high) if system.bounded else float('nan')}
    if neighbours is None:
        return {**out, 'logged_at_limit': float('nan'), 'chatter': float('nan')}
    logged = np.vstack(neighbours)
    out['logged_at_limit'] = at_limit(answer(logged), low, high) if system.bounded else float(
        'nan')
    out['chatter'] = chatter(answer, logged, probes.max(axis=0) - probes.min(axis=0), low, high)
    return out


def find_runs(paths: Iterable[Path]) -> list[Path]:
    """Return the runs named, or found under the directories named (each holding summary.json)."""
    runs: list[Path] = []
    for p in map(Path, paths):
        runs += [p] if (p / 'summary.json').is_file() else sorted(
            s.parent for s in p.rglob('summary.json') if not s.parent.name.endswith('.partial'))
    return runs


def bench_gate(runs: Iterable[Path]) -> list[dict[str, Any]]:
    """Gate figures of each run's actor and, on the same states, of the comb."""
    rows = []
    for run in runs:
        setup = load_setup(run / 'config.yaml')
        system = make_system(setup)
        low, high = system.state_box()
        probes = probe_states(low, high)
        module, sealed = load_run_actor(run)
        neighbours = gate_states_of(sealed, system.state_dim)
        row = {'run': str(run), 'system': setup.system.name, 'method': setup.method,
               **gate_figures(module, system, probes, neighbours)}
        if system.bounded:
            comb = CombActor(low, high, system.action_high)
            row.update({f'comb_{k}': v for k, v in
                        gate_figures(comb, system, probes, neighbours).items()})
        rows.append(row)
    return rows


def _tail(text: str, width: int) -> str:
    """Return ``text``, or its last ``width`` - 1 characters after an ellipsis."""
    return text if len(text) <= width else '…' + text[-(width - 1):]


def gate_table(rows: list[dict[str, Any]]) -> str:
    """Return the figures as a text table, one run a line, the comb's beside them."""
    head = (f"{'run':<52} {'method':<9} {'grid@lim':>8} {'log@lim':>8} {'chatter':>8}"
            f" {'comb grid':>9} {'comb log':>8} {'comb chat':>9}")
    lines = [head]
    for r in rows:
        lines.append(
            f"{_tail(r['run'], 52):<52} {r['method']:<9} {r['grid_at_limit']:>8.3f}"
            f" {r['logged_at_limit']:>8.3f} {r['chatter']:>8.3f}"
            f" {r.get('comb_grid_at_limit', float('nan')):>9.3f}"
            f" {r.get('comb_logged_at_limit', float('nan')):>8.3f}"
            f" {r.get('comb_chatter', float('nan')):>9.3f}"
        )
    return '\n'.join(lines)
