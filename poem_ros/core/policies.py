"""
Deterministic actors: raw physical states in, physical actions out, every transform inside.

An actor is exported with torch.export to ``actor.pt2`` (dynamic batch, float64), loadable with
``torch.export.load(path).module()`` and no project code; ``actor.state.pt`` keeps the state
dict with the JSON hyper-parameters that rebuild it.
"""

from __future__ import annotations

from collections.abc import Callable
import io
import json
from pathlib import Path
from typing import Any

import numpy as np
from poem_ros.atomic import atomic_write_bytes, atomic_write_from
from poem_ros.core.representation import Standardizer, StateMap
from poem_ros.errors import ConfigError
import torch
from torch import nn

__all__ = ['MLPActor', 'LinearActor', 'numpy_policy', 'build_actor', 'export_actor', 'save_state',
           'load_state', 'check_spec_sizes', 'MAX_PARAMETERS']

_ACTIVATIONS = {'relu': nn.ReLU, 'tanh': nn.Tanh, 'elu': nn.ELU, 'silu': nn.SiLU}


def _register_bound(module: nn.Module, action_dim: int, limit: torch.Tensor | None,
                    centre: torch.Tensor | None) -> None:
    """
    Register the actuator box as buffers.

    Half-width ``limit`` (saved with the weights) and ``centre`` (from the spec).
    """
    module.bounded = limit is not None
    module.register_buffer(
        'limit', (limit if limit is not None else torch.ones(action_dim)).to(torch.float64)
    )
    mid = centre if centre is not None else torch.zeros(action_dim)
    module.register_buffer('centre', mid.to(torch.float64), persistent=False)


class MLPActor(nn.Module):
    """
    u = centre + limit · tanh(MLP(standardise(φ(s)))) (plain MLP output when unbounded).

    From raw states.
    """

    def __init__(self, state_map: StateMap, input_scale: Standardizer, action_dim: int,
                 hidden: list[int], activation: str, limit: torch.Tensor | None,
                 centre: torch.Tensor | None = None) -> None:
        """
        Build the layers; the actuator box is ``centre`` ± ``limit`` (da,).

        In physical units (centre 0 where None); no box where ``limit`` is None.
        """
        super().__init__()
        if activation not in _ACTIVATIONS:
            raise ValueError(
                f'policy.activation must be one of {sorted(_ACTIVATIONS)}, got {activation!r}'
            )
        self.state_map = state_map
        self.input_scale = input_scale
        sizes = [state_map.model_dim, *hidden]
        layers: list[nn.Module] = []
        for a, b in zip(sizes[:-1], sizes[1:]):
            layers += [nn.Linear(a, b, dtype=torch.float64), _ACTIVATIONS[activation]()]
        layers.append(nn.Linear(sizes[-1], action_dim, dtype=torch.float64))
        self.net = nn.Sequential(*layers)
        _register_bound(self, action_dim, limit, centre)

    def forward(self, states: torch.Tensor) -> torch.Tensor:
        """Actions for a batch of raw states (n, ds)."""
        out = self.net(self.input_scale(self.state_map.forward(states)))
        return self.centre + self.limit * torch.tanh(out) if self.bounded else out


class LinearActor(nn.Module):
    """u = K s (+ b), diagonal or full gain, optionally squashed smoothly into a box."""

    def __init__(self, state_dim: int, action_dim: int, structure: str, init_gain: torch.Tensor,
                 limit: torch.Tensor | None, centre: torch.Tensor | None = None,
                 offset: bool = False) -> None:
        """``init_gain`` is (da, ds); 'diagonal' learns only its diagonal; ``offset`` adds b."""
        super().__init__()
        if structure not in ('diagonal', 'full'):
            raise ValueError(
                f"policy.gain_structure must be 'diagonal' or 'full', got {structure!r}"
            )
        if structure == 'diagonal' and state_dim != action_dim:
            raise ConfigError(
                'policy.gain_structure diagonal needs action_dim == state_dim; use full'
            )
        self.structure = structure
        init = init_gain.to(torch.float64)
        self.gain = nn.Parameter(
            torch.diagonal(init).clone() if structure == 'diagonal' else init.clone()
        )
        self.offset = (
            nn.Parameter(torch.zeros(action_dim, dtype=torch.float64)) if offset else None
        )
        _register_bound(self, action_dim, limit, centre)

    def matrix(self) -> torch.Tensor:
        """Return the gain K (da, ds)."""
        return torch.diag(self.gain) if self.structure == 'diagonal' else self.gain

    def forward(self, states: torch.Tensor) -> torch.Tensor:
        """Actions for a batch of raw states (n, ds)."""
        u = states @ self.matrix().T
        if self.offset is not None:
            u = u + self.offset
        if not self.bounded:
            return u
        return self.centre + self.limit * torch.tanh((u - self.centre) / self.limit)


def numpy_policy(module: nn.Module) -> Callable[[np.ndarray], np.ndarray]:
    """Wrap an actor module as a numpy (n, ds) → (n, da) policy."""
    def policy(states: np.ndarray) -> np.ndarray:
        """Return the module's actions for a batch of raw states."""
        with torch.no_grad():
            return module(torch.as_tensor(np.asarray(states, dtype=np.float64))).numpy()
    return policy


def build_actor(spec: dict[str, Any], state_map: StateMap, input_scale: Standardizer) -> nn.Module:
    """Rebuild an actor from its JSON spec (what :func:`save_state` stores)."""
    limit = (
        torch.as_tensor(spec['limit'], dtype=torch.float64)
        if spec.get('limit') is not None
        else None
    )
    centre = (
        torch.as_tensor(spec['centre'], dtype=torch.float64)
        if spec.get('centre') is not None
        else None
    )
    if spec['kind'] == 'mlp':
        return MLPActor(
            state_map,
            input_scale,
            spec['action_dim'],
            list(spec['hidden']),
            spec['activation'],
            limit,
            centre,
        )
    if spec['kind'] == 'linear':
        init = torch.as_tensor(spec['init_gain'], dtype=torch.float64).reshape(
            spec['action_dim'], spec['state_dim']
        )
        return LinearActor(
            spec['state_dim'], spec['action_dim'], spec['structure'], init, limit, centre,
            bool(spec.get('offset', False)),
        )
    raise ValueError(f"policy.kind must be 'mlp' or 'linear', got {spec['kind']!r}")


def export_actor(actor: nn.Module, state_dim: int, path: Path) -> None:
    """torch.export the actor with a dynamic batch dimension and save it atomically."""
    actor = actor.eval()
    example = torch.zeros(2, state_dim, dtype=torch.float64)
    batch = torch.export.Dim('batch', min=1, max=1 << 20)
    with torch.no_grad():
        program = torch.export.export(actor, (example,), dynamic_shapes=({0: batch},))
    # into memory first: torch's own zip writer, failing on a full disk, aborts the process
    atomic_write_from(path, lambda buf: torch.export.save(program, buf))


def save_state(
    actor: nn.Module,
    spec: dict[str, Any],
    state_map: StateMap,
    input_scale: Standardizer,
    path: Path,
) -> None:
    """State dict plus the JSON hyper-parameters that rebuild the actor."""
    buf = io.BytesIO()
    torch.save({'state_dict': actor.state_dict(), 'spec': json.dumps(spec),
                'state_map': json.dumps(state_map.to_dict()),
                'input_mean': input_scale.mean, 'input_std': input_scale.std}, buf)
    atomic_write_bytes(Path(path), buf.getvalue())


def load_state(path: Path) -> tuple[nn.Module, dict[str, Any]]:
    """Rebuild an actor saved by :func:`save_state`."""
    return actor_from_blob(torch.load(str(path), weights_only=True))


MAX_DIM = 4096
"""The widest state, action or hidden layer an actor file may ask for."""
MAX_LAYERS = 16
MAX_PARAMETERS = 20_000_000
"""160 MB of float64 weights: far above any actor of ours, far below what hurts a robot's PC."""


def _size(value: Any, what: str) -> int:
    """Return ``value`` if it is an int from 1 to :data:`MAX_DIM`; ConfigError naming it if not."""
    if isinstance(value, bool) or not isinstance(value, int) or not 1 <= value <= MAX_DIM:
        raise ConfigError(
            f'{what} must be a whole number from 1 to {MAX_DIM}, got {value!r}'[:200]
        )
    return value


def _indices(value: Any, ds: int) -> bool:
    """Whether ``value`` is a list of distinct state indices (0 … ds − 1)."""
    return isinstance(value, list) and len(set(value)) == len(value) and all(
        isinstance(i, int) and not isinstance(i, bool) and 0 <= i < ds for i in value)


def check_spec_sizes(spec: Any, state_map: Any) -> None:
    """
    Refuse an actor spec whose sizes are not whole, bounded numbers, before anything is allocated.

    An actor file is untrusted: ``hidden: [40000, 40000, 40000]`` would ask for 12.8 GB.
    """
    if not isinstance(spec, dict) or not isinstance(state_map, dict):
        raise ConfigError('actor spec and state map must be JSON objects')
    ds = _size(spec.get('state_dim'), 'actor spec state_dim')
    da = _size(spec.get('action_dim'), 'actor spec action_dim')
    angles, dropped = state_map.get('angles', []), state_map.get('dropped', [])
    if _size(state_map.get('state_dim'), 'state map state_dim') != ds or not (
            _indices(angles, ds) and _indices(dropped, ds) and len(dropped) < ds):
        raise ConfigError('actor state map does not fit its spec')
    hidden = spec.get('hidden', [])
    if not isinstance(hidden, list) or len(hidden) > MAX_LAYERS:
        raise ConfigError(f'actor spec hidden must be a list of at most {MAX_LAYERS} sizes')
    if spec.get('kind') == 'mlp':
        widths = [_size(h, 'actor spec hidden size') for h in hidden]
        sizes = [ds + len(angles) - len(dropped), *widths, da]
        count = sum(a * b + b for a, b in zip(sizes[:-1], sizes[1:]))
    else:
        count = da * ds + da
    if count > MAX_PARAMETERS:
        raise ConfigError(
            f'actor spec asks for {count} parameters (more than {MAX_PARAMETERS}): refused'
        )


def actor_from_blob(blob: dict[str, Any]) -> tuple[nn.Module, dict[str, Any]]:
    """
    Rebuild an actor from the tensors and JSON strings :func:`save_state` wrote.

    Loaded weights-only; its sizes checked (:func:`check_spec_sizes`) before it is built.
    """
    spec = json.loads(blob['spec'])
    sm = json.loads(blob['state_map'])
    check_spec_sizes(spec, sm)
    actor = build_actor(spec, StateMap.from_dict(sm),
                        Standardizer(blob['input_mean'], blob['input_std']))
    actor.load_state_dict(blob['state_dict'])
    return actor, spec
