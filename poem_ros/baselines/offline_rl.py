"""
d3rlpy's offline-RL baselines (TD3+BC, IQL, CQL, BC) on our transitions, as `poem fit` runs.

Each algorithm runs with d3rlpy's defaults; the only setting we add is the action scaler that maps
the actuator box (or, for an unbounded LQR, the data's range) onto the [-1, 1] of its tanh
policies. Observations are the mixture's state representation ((cos θ, sin θ, θ̇) for the
pendulum, as gymnasium observes it). The trained greedy policy is wrapped so actor.pt2 takes raw
states in physical units like every other run, and the true system is never consulted.
d3rlpy is the optional extra ``poem_ros[baselines]``.
"""

from __future__ import annotations

from collections.abc import Callable
import contextlib
import io
import json
import logging
from pathlib import Path
import sys
import time
from typing import Any

import numpy as np
from poem_ros.atomic import atomic_path, atomic_write_bytes
from poem_ros.baselines.episodes import episode_rows, EpisodeRows
from poem_ros.baselines.settings import OFFLINE_RL
from poem_ros.core.dataset import Transitions
from poem_ros.core.policies import check_spec_sizes
from poem_ros.core.representation import StateMap
from poem_ros.errors import BaselineError
import torch
from torch import nn

__all__ = [
    'BaselineError',
    'GreedyActor',
    'action_box',
    'd3rlpy_dataset',
    'greedy_actor',
    'greedy_from_blob',
    'make_algorithm',
    'save_greedy_state',
    'parameter_count',
    'require_d3rlpy',
    'save_algorithm',
    'train',
]

_CONFIG_CLASS = {
    'td3bc': 'TD3PlusBCConfig',
    'iql': 'IQLConfig',
    'cql': 'CQLConfig',
    'bc': 'BCConfig',
}


def require_d3rlpy() -> Any:
    """
    Import d3rlpy with its log lines sent to stderr (our stdout carries results).

    Explain how to get it.
    """
    try:
        with contextlib.redirect_stderr(
            io.StringIO()
        ):  # gym 0.26 (d3rlpy imports it, we never use it) prints a notice
            import d3rlpy  # the optional extra poem_ros[baselines]: without it, a one-line error
        import structlog  # d3rlpy's logger, installed with it
    except ImportError as exc:
        raise BaselineError(
            'the d3rlpy baselines need the optional extra: pip install "poem_ros[baselines]" '
            f'(d3rlpy==2.8.1); import failed: {exc}'
        ) from None
    structlog.configure(logger_factory=structlog.PrintLoggerFactory(file=sys.stderr),
                        wrapper_class=structlog.make_filtering_bound_logger(logging.WARNING))
    return d3rlpy


def export_d3rlpy(data: Transitions, path: Path) -> None:
    """
    Our transitions as d3rlpy's MDPDataset file (raw states, episodes as logged).

    Written atomically.
    """
    dataset, _ = d3rlpy_dataset(data, StateMap(data.states.shape[1], ()))
    with (
        atomic_path(Path(path), suffix='.h5') as tmp,
        open(tmp, 'w+b') as fh,
    ):  # h5py reads what it writes
        dataset.dump(fh)


def d3rlpy_dataset(data: Transitions, state_map: StateMap) -> tuple[Any, EpisodeRows]:
    """
    Return an MDPDataset holding exactly our transitions.

    Raises if d3rlpy would see a different count.
    """
    d3rlpy = require_d3rlpy()
    with torch.no_grad():
        obs = state_map.forward(torch.as_tensor(data.states)).numpy()
        nxt = state_map.forward(torch.as_tensor(data.next_states)).numpy()
    rows = episode_rows(data, obs, nxt)
    dataset = d3rlpy.dataset.MDPDataset(
        rows.observations,
        rows.actions,
        rows.rewards,
        rows.terminals,
        rows.timeouts,
        action_space=d3rlpy.constants.ActionSpace.CONTINUOUS,
    )
    if dataset.transition_count != len(data):
        raise BaselineError(
            f'd3rlpy sees {dataset.transition_count} transitions in the dataset, we gave it '
            f'{len(data)}'
        )
    return dataset, rows


def action_box(
    data: Transitions, low: np.ndarray, high: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Return the actuator box where it is finite, the data's action range where it is not."""
    lo = np.where(np.isfinite(low), low, data.actions.min(axis=0))
    hi = np.where(np.isfinite(high), high, data.actions.max(axis=0))
    if np.any(hi <= lo):
        raise BaselineError('the actions span no range; a policy cannot be learned from them')
    return lo, hi


def make_algorithm(method: str, low: np.ndarray, high: np.ndarray) -> Any:
    """d3rlpy's algorithm with its default settings and our action box, on the CPU."""
    d3rlpy = require_d3rlpy()
    if method not in _CONFIG_CLASS:
        raise BaselineError(f"unknown baseline {method!r}; one of {', '.join(OFFLINE_RL)}")
    scaler = d3rlpy.preprocessing.MinMaxActionScaler(minimum=low, maximum=high)
    return getattr(d3rlpy.algos, _CONFIG_CLASS[method])(action_scaler=scaler).create(
        device='cpu:0'
    )


class GreedyActor(nn.Module):
    """
    Raw float64 states → d3rlpy's greedy (tanh-squashed) action → actuator units.

    For torch.export.
    """

    def __init__(
        self, head: nn.Module, state_map: StateMap, low: np.ndarray, high: np.ndarray
    ) -> None:
        """Wrap d3rlpy's policy ``head`` between the state map and the action box."""
        super().__init__()
        self.head = head
        self.state_map = state_map
        self.register_buffer('low', torch.as_tensor(low, dtype=torch.float32))
        self.register_buffer('high', torch.as_tensor(high, dtype=torch.float32))

    def forward(self, states: torch.Tensor) -> torch.Tensor:
        """Actions in physical units for a batch of raw states."""
        obs = self.state_map.forward(states).to(torch.float32)
        unit = self.head(obs).squashed_mu
        return (self.low + (unit + 1.0) * 0.5 * (self.high - self.low)).to(torch.float64)


def greedy_actor(algo: Any, state_map: StateMap, low: np.ndarray, high: np.ndarray) -> GreedyActor:
    """Wrap a trained algorithm's policy (BC: its imitator) with our state map and action box."""
    modules = algo.impl.modules
    head = modules.imitator if hasattr(modules, 'imitator') else modules.policy
    return GreedyActor(head, state_map, low, high).eval()


def save_greedy_state(actor: GreedyActor, method: str, observation_dim: int, path: Path) -> None:
    """
    Save the greedy actor as tensors and JSON only (``actor.state.pt``).

    d3rlpy rebuilds the network from the method and the sizes, so a policy server loads it without
    unpickling anything.
    """
    buf = io.BytesIO()
    torch.save(
        {
            'kind': 'd3rlpy',
            'method': method,
            'observation_dim': int(observation_dim),
            'action_dim': int(actor.low.numel()),
            'state_map': json.dumps(actor.state_map.to_dict()),
            'low': actor.low,
            'high': actor.high,
            'head': actor.head.state_dict(),
        },
        buf,
    )
    atomic_write_bytes(Path(path), buf.getvalue())


def greedy_from_blob(blob: dict[str, Any]) -> GreedyActor:
    """
    Rebuild a greedy actor from what :func:`save_greedy_state` wrote (loaded weights-only).

    Its sizes are checked before d3rlpy allocates the network (d3rlpy's default widths).
    """
    sm = json.loads(blob['state_map'])
    check_spec_sizes({'kind': 'd3rlpy', 'state_dim': sm.get('state_dim'),
                      'action_dim': blob.get('action_dim')}, sm)
    if not 1 <= int(blob['observation_dim']) <= 2 * int(sm['state_dim']):
        raise BaselineError(
            f"observation_dim {blob['observation_dim']} does not fit the state map"
        )
    low, high = blob['low'].double().numpy(), blob['high'].double().numpy()
    algo = make_algorithm(str(blob['method']), low, high)
    algo.create_impl((int(blob['observation_dim']),), int(blob['action_dim']))
    actor = greedy_actor(algo, StateMap.from_dict(sm), low, high)
    actor.head.load_state_dict(blob['head'])
    return actor.eval()


def train(algo: Any, dataset: Any, steps: int, steps_per_epoch: int,
          on_epoch: Callable[[dict[str, Any]], None] = lambda _: None,
          should_stop: Callable[[], bool] | None = None) -> list[dict[str, Any]]:
    """Run d3rlpy's fitter for ``steps`` gradient steps; one metrics row per epoch."""
    d3rlpy = require_d3rlpy()
    per_epoch = min(steps_per_epoch, steps)
    if steps % per_epoch:
        raise BaselineError(
            f'{steps} gradient steps are not a whole number of {per_epoch}-step epochs'
        )
    history: list[dict[str, Any]] = []
    t0 = time.perf_counter()
    fitter = algo.fitter(dataset, n_steps=steps, n_steps_per_epoch=per_epoch,
                         logger_adapter=d3rlpy.logging.NoopAdapterFactory(), show_progress=False)
    for epoch, metrics in fitter:
        row = {'iteration': epoch * per_epoch, 'epoch': epoch, 'seconds': time.perf_counter() - t0,
               **{k: float(v) for k, v in metrics.items() if not k.startswith('time_')}}
        history.append(row)
        on_epoch(row)
        if should_stop is not None and should_stop():
            break
    return history


def parameter_count(algo: Any) -> int:
    """Trainable parameters of every network of the algorithm (its model size)."""
    seen: set[int] = set()
    total = 0
    for module in vars(algo.impl.modules).values():
        if isinstance(module, nn.Module):
            for p in module.parameters():
                if id(p) not in seen:
                    seen.add(id(p))
                    total += p.numel()
    return total


def save_algorithm(algo: Any, path: Path) -> None:
    """
    d3rlpy's own save (config + weights).

    So the trained algorithm can be reloaded with d3rlpy.
    """
    algo.save(str(path))
