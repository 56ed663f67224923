"""
EM's shards on Ray workers.

Each shard put in the object store once, every E-step a task per shard.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
from poem_ros.core.mixture import outer_rows, shard_slices, Statistics
from poem_ros.scale.cluster import connect
import torch

__all__ = ['RayShards']


def _on_shard(fn: Callable[..., Statistics], x: np.ndarray, extra: tuple[Any, ...],
              args: tuple[Any, ...]) -> Statistics:
    """``fn`` on one shard, in a worker."""
    xt = torch.as_tensor(x, dtype=torch.float64)
    return fn(xt, outer_rows(xt), *extra, *args)


class RayShards:
    """
    Row slices of an array held by Ray.

    :meth:`apply` runs one task per shard on the cluster's workers.
    """

    def __init__(self, x: np.ndarray, shard_rows: int | None, workers: int = 0) -> None:
        """
        Put every shard in the object store.

        ``shard_rows`` rows each; the whole array as one when None.
        """
        self._ray = connect(cpus=workers)
        self.rows = int(x.shape[0])
        self.slices = shard_slices(self.rows, shard_rows)
        self._refs = [
            self._ray.put(np.ascontiguousarray(x[sl], dtype=np.float64)) for sl in self.slices
        ]
        self._task = self._ray.remote(num_cpus=1)(_on_shard)

    def apply(
        self, fn: Callable[..., Statistics], *args: Any, per_shard: list[Any] | None = None
    ) -> list[Statistics]:
        """``fn`` on every shard as Ray tasks, results in shard order."""
        params = self._ray.put(args)
        futures = [self._task.remote(fn, ref, () if per_shard is None else (per_shard[i],), params)
                   for i, ref in enumerate(self._refs)]
        return self._ray.get(futures)
