"""
Whether a run may be served: its actor rebuilt from checked bytes and judged on states (ROS-free).

The policy server's load gate, which `poem evaluate`, `poem bench gate` and the tests use too. A
run is trusted as a whole or not at all (:func:`load_run_actor`: every file its summary.json lists
read once and checked against its hashes and, with a key, the signature; the actor rebuilt from
the weights-only ``actor.state.pt``, ``actor.pt2`` never loaded). The rebuilt actor is served only
once it answers finite actions within the limits on a grid over the state box and on the run's
logged states, is at a limit on no more than ``max_saturated`` of its commands on either, and goes
back and forth across its action range on no more than ``max_chatter`` of the short lines through
the logged states (:func:`check_actor`). Every refusal is an :class:`~poem_ros.errors.ActorError`.
"""

from __future__ import annotations

from collections.abc import Callable
import io
from pathlib import Path

import numpy as np
from poem_ros.baselines.offline_rl import greedy_from_blob
from poem_ros.core.policies import actor_from_blob
from poem_ros.envs.base import System
from poem_ros.envs.systems import box_grid
from poem_ros.errors import ActorError, PoemError, RunError
from poem_ros.learn.run_seal import check_path_text, gate_states_of, read_sealed_run, SealedRun
import torch

Answer = torch.nn.Module | Callable[[np.ndarray], np.ndarray]
"""An actor as the gate asks it: a torch module, or a function of float64 states (n, ds)."""

__all__ = [
    'Answer',
    'rebuild_actor',
    'load_run_actor',
    'probe_states',
    'trusted_path',
    'load_checked_actor',
    'check_actor',
    'chatter',
    'at_limit',
]


def rebuild_actor(data: bytes) -> torch.nn.Module:
    """
    Return the actor the bytes of an ``actor.state.pt`` describe.

    Loaded weights-only (tensors and JSON: nothing in the file can run), its sizes checked before
    anything is allocated: POEM's and NOPG's actors by
    :func:`~poem_ros.core.policies.actor_from_blob`, a d3rlpy baseline's greedy policy rebuilt by
    d3rlpy from its method and sizes. No actor is ever loaded from ``actor.pt2`` (torch.export
    unpickles parts of it).
    """
    blob = torch.load(io.BytesIO(data), weights_only=True)
    if not isinstance(blob, dict):
        raise RunError(f'actor.state.pt holds a {type(blob).__name__}, not weights of an actor')
    if blob.get('kind') == 'd3rlpy':
        return greedy_from_blob(blob)
    return actor_from_blob(blob)[0].eval()


def load_run_actor(path: str | Path, root: Path | None = None,
                   key: bytes | None = None) -> tuple[torch.nn.Module, SealedRun]:
    """
    Return a run's actor, rebuilt from the very bytes its seal was checked on, and the run.

    :func:`~poem_ros.learn.run_seal.read_sealed_run` refuses it whole (files outside ``root``,
    a hash that does not match, a bad signature with ``key``); RunError if the weights do not
    rebuild.
    """
    sealed = read_sealed_run(path, root, key)
    try:
        return rebuild_actor(sealed.data['actor.state.pt']), sealed
    except PoemError as exc:
        raise RunError(f'{sealed.run}/actor.state.pt: {exc}') from None
    except Exception as exc:  # noqa: BLE001 - weights that do not rebuild are unusable
        raise RunError(
            f'cannot rebuild the actor of {sealed.run} from actor.state.pt: {type(exc).__name__}:'
            f' {str(exc).splitlines()[0][:200] if str(exc) else ""}'
        ) from None


def probe_states(
    low: np.ndarray, high: np.ndarray, per_axis: int = 11, cap: int = 1331
) -> np.ndarray:
    """
    States an actor is checked on before it is served.

    A grid over the box (seeded uniform draws where a grid would exceed ``cap`` states), its centre
    included.
    """
    ds = low.size
    if per_axis ** ds <= cap:
        return box_grid(low, high, per_axis)
    draws = np.random.default_rng(0).uniform(low, high, size=(cap - 1, ds))
    return np.vstack([(low + high) / 2.0, draws])


def trusted_path(path: str | Path, root: Path) -> Path:
    """
    Return an announced actor path, resolved, if it lies inside the trusted ``root``.

    Refused before it is opened (a path too long or holding a control character before it is even
    looked at).
    """
    try:
        real, base = Path(check_path_text(str(path), 'announced path')).resolve(), root.resolve()
    except (PoemError, OSError, ValueError) as exc:
        raise ActorError(str(exc)[:300]) from None
    if not real.is_relative_to(base):
        raise ActorError(
            f'{path} is outside policy_server.actor_dir {base}: refused without opening it'
        )
    return real


def load_checked_actor(path: str | Path, system: System, states: np.ndarray,
                       max_saturated: float = 1.0, root: Path | None = None,
                       key: bytes | None = None,
                       max_chatter: float = 1.0) -> tuple[torch.nn.Module, SealedRun]:
    """
    Load a run's actor as a whole and check it on ``states`` and the run's (:func:`check_actor`).

    ``path`` is a run directory, its ``actor.pt2`` or its ``actor.state.pt``. Every file its
    summary.json lists is read once (inside ``root``: default the run itself), checked against its
    SHA-256 (and, with ``key``, the signature) and the actor rebuilt from those bytes of
    ``actor.state.pt``; ``actor.pt2`` is hashed, never loaded, since torch.export unpickles parts
    of it.
    """
    try:
        module, sealed = load_run_actor(path, root, key)
        neighbours = gate_states_of(sealed, system.state_dim)
    except PoemError as exc:
        raise ActorError(str(exc)) from None
    check_actor(module, sealed.run, system, states, max_saturated, neighbours, max_chatter)
    return module, sealed


def at_limit(out: np.ndarray, low: np.ndarray, high: np.ndarray) -> float:
    """Fraction of commands (each actuator at each state) at an action limit."""
    margin = 0.0005 * (high - low)
    return float(((out >= high - margin) | (out <= low + margin)).mean())


SEGMENT = 0.25
"""Length of the gate's lines through logged states, as a fraction of the state box's width."""
SEGMENT_POINTS = 33


def _flips(x: np.ndarray) -> np.ndarray:
    """Sign changes along the last axis among the entries beyond half the range (|x| > 0.5)."""
    sure = np.abs(x) > 0.5
    idx = np.maximum.accumulate(np.where(sure, np.arange(x.shape[-1]), 0), axis=-1)
    last = np.take_along_axis(np.where(sure, np.sign(x), 0.0), idx, axis=-1)
    return (last[..., 1:] * last[..., :-1] < 0).sum(axis=-1)


def chatter(answer: Callable[[np.ndarray], np.ndarray], states: np.ndarray, width: np.ndarray,
            low: np.ndarray | None = None, high: np.ndarray | None = None) -> float:
    """
    Fraction of short lines through logged states on which a command goes back and forth.

    The worst state axis's fraction. One line per state and axis, a quarter of the box wide,
    centred on the state: back and forth is two or more jumps between beyond-half-limit commands
    of opposite sign. A learned actor crosses a switching surface at most once in so short a span;
    a comb of hostile weights does so on every line along its axis. Without limits, half the 99th
    percentile of |command| stands in for half the limit.
    """
    n, ds = states.shape
    t = np.linspace(-0.5, 0.5, SEGMENT_POINTS) * SEGMENT
    offsets = t[None, :, None] * (np.eye(ds) * width)[:, None, :]
    lines = (states[:, None, None, :] + offsets[None]).reshape(-1, ds)
    out = answer(lines).reshape(n * ds, SEGMENT_POINTS, -1)
    if low is None or high is None:
        centre = np.zeros(out.shape[-1])
        half = np.maximum(np.percentile(np.abs(out), 99, axis=(0, 1)), 1e-12)
    else:
        centre, half = (high + low) / 2.0, (high - low) / 2.0
    x = np.moveaxis((out - centre) / half, 1, -1)
    back_and_forth = (_flips(x) >= 2).any(axis=-1).reshape(n, ds)
    return float(back_and_forth.mean(axis=0).max())


def check_actor(module: Answer, p: Path, system: System, states: np.ndarray,
                max_saturated: float = 1.0,
                neighbours: tuple[np.ndarray, np.ndarray] | None = None,
                max_chatter: float = 1.0) -> Answer:
    """
    Return ``module`` if it passes the load gate; ``p`` names it if not.

    ``module`` is a torch actor or any function of (n, ds) float64 states (an ONNX session's).

    On the box ``states`` and on the run's logged ``neighbours`` (s, s′): shape (n, da), finite,
    within the action limits, at a limit on no more than ``max_saturated`` of its commands on
    either set, and going back and forth across its range (:func:`chatter`) on no more than
    ``max_chatter`` of the lines through the logged states.
    """
    sets = {'probe states': states}
    if neighbours is not None:
        sets['logged states'] = np.vstack(neighbours)
    outs = {name: _answer(module, p, system, x) for name, x in sets.items()}
    for name, out in outs.items():
        _within_limits(out, p, system, name, max_saturated)
    if neighbours is not None:
        low, high = (system.action_low, system.action_high) if system.bounded else (None, None)
        width = states.max(axis=0) - states.min(axis=0)
        flips = chatter(lambda x: _answer(module, p, system, x), sets['logged states'], width,
                        low, high)
        if flips > max_chatter:
            raise ActorError(
                f'actor {p} goes back and forth across its action range on {flips:.0%} of the'
                f' short lines through {len(sets["logged states"])} logged states (more than'
                f' policy_server.max_chatter {max_chatter:.0%}): refused'
            )
    return module


def _answer(module: Answer, p: Path, system: System, states: np.ndarray) -> np.ndarray:
    """Return the actor's (n, da) answer on ``states``; ActorError if it fails or misshapes."""
    try:
        if isinstance(module, torch.nn.Module):
            with torch.no_grad():
                out = module(torch.as_tensor(states, dtype=torch.float64)).numpy()
        else:
            out = np.asarray(module(np.asarray(states, dtype=np.float64)))
    except Exception as exc:  # noqa: BLE001 - an actor that cannot answer is unusable
        raise ActorError(f'actor {p} fails on the probe states: {type(exc).__name__}: '
                         f'{str(exc).splitlines()[0][:200] if str(exc) else ""}') from None
    n, da = len(states), system.action_dim
    if out.shape != (n, da) or not np.all(np.isfinite(out)):
        raise ActorError(
            f'actor {p} maps a ({n}, {system.state_dim}) batch to shape {out.shape} (need ({n},'
            f' {da}), finite)'
        )
    return out


def _within_limits(out: np.ndarray, p: Path, system: System, name: str,
                   max_saturated: float) -> None:
    """Raise ActorError if ``out`` leaves the action box or sits at its limit too often."""
    if not system.bounded:
        return
    low, high = system.action_low, system.action_high
    outside = np.abs(out - system.clip_actions(out)) > 1e-6 * (
        1.0 + np.maximum(np.abs(low), np.abs(high))
    )
    if outside.any():
        raise ActorError(
            f'actor {p} answers beyond the action limits ({out.min():.3g} … {out.max():.3g}'
            f' against {low.tolist()} … {high.tolist()}) on {int(outside.any(axis=1).sum())}'
            f' of {len(out)} {name}'
        )
    saturated = at_limit(out, low, high)
    if saturated > max_saturated:
        raise ActorError(
            f'actor {p} is at its action limit on {saturated:.0%} of its commands (each'
            f' actuator at {len(out)} {name}; more than policy_server.max_saturated'
            f' {max_saturated:.0%})'
        )
