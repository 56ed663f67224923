"""
Gradient ascent on Ĵ with Adam, checkpoint selection by held-out models, and a resumable state.

Steps whose Ĵ leaves the range any policy could reach under the data's rewards ([min r, max r]/(1 −
γ)) are rejected and the learning rate halved: such a Ĵ is the reward regression extrapolating, not
a better policy. The returned actor is the checkpoint that scores best on the held-out objective
when there is one, else the last iterate whose Ĵ was checked. A checkpoint holds tensors and
numbers only (loaded with ``weights_only=True``: nothing in it can run) and the identity of the fit
that wrote it; resuming a fit of anything else is refused.
"""

from __future__ import annotations

from collections.abc import Callable
import copy
from dataclasses import dataclass, field
import io
import json
import math
from pathlib import Path
import time
from typing import Any

from poem_ros.atomic import atomic_write_bytes
from poem_ros.core.poem import EnsembleObjective
from poem_ros.errors import RunError, SingularSystemError
import torch
from torch import nn

__all__ = ['OptimiserSettings', 'OptimisationResult', 'optimise']


@dataclass(frozen=True)
class OptimiserSettings:
    """Adam and loop settings."""

    lr: float = 3e-3
    iterations: int = 600
    seed: int = 0
    eval_every: int = 25
    checkpoint_every: int = 50
    j_bounds: tuple[float, float] = (float('-inf'), float('inf'))


@dataclass
class OptimisationResult:
    """The selected actor's state, where it came from and the per-iteration metrics."""

    best_state: dict[str, torch.Tensor]
    best_iteration: int
    best_score: float
    final_j_hat: float
    history: list[dict[str, Any]] = field(default_factory=list)
    rejected_steps: int = 0


def _grad_norm(actor: nn.Module) -> float:
    """Euclidean norm of the accumulated gradient."""
    grads = [p.grad.reshape(-1) for p in actor.parameters() if p.grad is not None]
    return float(torch.cat(grads).norm()) if grads else 0.0


def _save_checkpoint(
    path: Path,
    actor: nn.Module,
    opt: torch.optim.Optimizer,
    it: int,
    best: dict[str, Any],
    history: list[dict[str, Any]],
    last_good: dict[str, torch.Tensor] | None,
    last_j: float,
    identity: str,
    objective: dict[str, Any],
) -> None:
    """Everything needed to resume (the objective's learned state too), written atomically."""
    buf = io.BytesIO()
    torch.save(
        {
            'actor': actor.state_dict(),
            'optimizer': opt.state_dict(),
            'iteration': it,
            'best': best,
            'history': json.dumps(history),
            'last_good': last_good,
            'last_j': last_j,
            'identity': identity,
            'objective': objective,
        },
        buf,
    )
    atomic_write_bytes(path, buf.getvalue())


def _load_checkpoint(path: Path, identity: str) -> dict[str, Any]:
    """
    Return a checkpoint's contents, weights only.

    Refused when it is unreadable or of another fit.
    """
    try:
        blob = torch.load(str(path), weights_only=True)
    except (
        Exception
    ) as exc:  # noqa: BLE001 - a corrupt or crafted file: say so, keep it for inspection
        raise RunError(
            f'{path} cannot be resumed from ({type(exc).__name__}:'
            f' {str(exc).splitlines()[0][:160]}); move it away or fit with --restart'
        ) from None
    if blob.get('identity') != identity:
        raise RunError(
            f'{path} is the checkpoint of another fit (config, data, seed or method changed);'
            ' resuming it would mix the two: fit into another --out, or pass --restart to start'
            ' this one afresh'
        )
    return blob


def optimise(
    actor: nn.Module,
    objective: EnsembleObjective,
    settings: OptimiserSettings,
    holdout: EnsembleObjective | None = None,
    checkpoint: Path | None = None,
    on_iteration: Callable[[dict[str, Any]], None] | None = None,
    should_stop: Callable[[], bool] | None = None,
    identity: str = '',
) -> OptimisationResult:
    """
    Maximise Ĵ, resuming from ``checkpoint`` when this fit wrote it.

    Resumes when the checkpoint exists and was written by the fit named ``identity``; calls
    ``on_iteration`` with metrics.
    """
    torch.manual_seed(settings.seed)
    opt = torch.optim.Adam(actor.parameters(), lr=settings.lr)
    history: list[dict[str, Any]] = []
    start = 0
    best: dict[str, Any] = {
        'state': copy.deepcopy(actor.state_dict()),
        'iteration': 0,
        'score': float('-inf'),
    }
    last_j = float('nan')
    last_good: dict[str, torch.Tensor] | None = None
    if checkpoint is not None and Path(checkpoint).is_file():
        blob = _load_checkpoint(Path(checkpoint), identity)
        actor.load_state_dict(blob['actor'])
        opt.load_state_dict(blob['optimizer'])
        start, best, history = int(blob['iteration']), blob['best'], json.loads(blob['history'])
        last_good, last_j = blob['last_good'], float(blob['last_j'])
        objective.load_state_dict(blob.get('objective', {}))
    lo, hi = settings.j_bounds
    rejected = sum(1 for h in history if h.get('rejected'))
    for it in range(start, settings.iterations + 1):
        if should_stop is not None and should_stop():
            break
        scored = holdout is not None and (
            it % settings.eval_every == 0 or it == settings.iterations
        )
        if scored:
            assert holdout is not None
            try:
                score = holdout.evaluate(actor)[0]
            except SingularSystemError:
                score = float('-inf')
            if score > best['score']:
                best = {
                    'state': copy.deepcopy(actor.state_dict()),
                    'iteration': it,
                    'score': score,
                }
        if it == settings.iterations:
            break
        t0 = time.perf_counter()
        opt.zero_grad(set_to_none=True)
        try:
            j, members = objective.backward(actor, scale=-1.0)
        except SingularSystemError:
            j, members = float('nan'), []
        ok = lo <= j <= hi
        gnorm = _grad_norm(actor) if ok else float('nan')
        if ok or last_good is None:
            if ok:
                last_good = copy.deepcopy(actor.state_dict())
                last_j = j
            if math.isfinite(gnorm) or not ok:
                opt.step()
        else:
            rejected += 1
            actor.load_state_dict(last_good)
            for group in opt.param_groups:
                group['lr'] *= 0.5
            opt.zero_grad(set_to_none=True)
        row: dict[str, Any] = {
            'iteration': it,
            'j_hat': j,
            'grad_norm': gnorm,
            'seconds': time.perf_counter() - t0,
            'lr': opt.param_groups[0]['lr'],
        }
        if len(members) > 1:
            row['j_members'] = members
        if scored:
            row['j_holdout'] = score
        if not ok:
            row['rejected'] = True
        history.append(row)
        if on_iteration is not None:
            on_iteration(row)
        if (
            checkpoint is not None
            and settings.checkpoint_every
            and (it + 1) % settings.checkpoint_every == 0
        ):
            _save_checkpoint(
                Path(checkpoint), actor, opt, it + 1, best, history, last_good, last_j, identity,
                objective.state_dict(),
            )
    if holdout is None:
        if last_good is not None:
            actor.load_state_dict(last_good)
        best = {
            'state': copy.deepcopy(actor.state_dict()),
            'iteration': len(history),
            'score': last_j,
        }
    return OptimisationResult(
        best['state'], int(best['iteration']), float(best['score']), last_j, history, rejected
    )
