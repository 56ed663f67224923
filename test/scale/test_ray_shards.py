"""EM's shards on Ray workers give the mixture EM gives on the whole data in this process."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
from poem_ros.core.mixture import EMSettings, fit_mixture
import pytest

ray = pytest.importorskip('ray')


@pytest.fixture
def cluster():
    """Ray started in this process with two CPUs, stopped afterwards."""
    from poem_ros.scale.cluster import connect
    connect(cpus=2)
    yield
    ray.shutdown()


def test_ray_shards_equal_whole_data_em(cluster) -> None:
    rng = np.random.default_rng(0)
    x = np.concatenate([rng.normal(c, 1.0, (700, 5)) for c in range(3)])
    x = (x - x.mean(0)) / x.std(0)
    settings = EMSettings(block_split=2, tol=0.0, max_iter=25, seed=1)
    whole = fit_mixture(x, 4, settings)
    sharded = fit_mixture(x, 4, replace(settings, shard_rows=500, engine='ray'))
    assert len(sharded.history) == len(whole.history) == 25
    for a, b in ((whole.weights, sharded.weights), (whole.means, sharded.means),
                 (whole.covariances, sharded.covariances)):
        assert float((a - b).abs().max()) <= 1e-9
