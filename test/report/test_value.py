"""`poem value` and `poem gradcheck` check the models `poem fit` learns from: every guard.ensemble mixture."""

from __future__ import annotations

import numpy as np
import torch
from tiny_lqr import LQR

from poem_ros.config import load_config
from poem_ros.envs.generators import generate
from poem_ros.pipeline import fit_ensemble, objective_for
from poem_ros.report.gradcheck import gradcheck
from poem_ros.report.value import behaviour_actor, value_prediction


def _config(ensemble: int) -> dict:
    return load_config(None, overrides={**LQR, 'mixture': {'components': [6]}, 'guard': {'ensemble': ensemble},
                                        'transition': {'integral': 'unscented'}, 'evaluate': {'value_grid': 4}})


def test_value_of_an_ensemble_is_the_mean_of_its_mixtures() -> None:
    torch.set_num_threads(1)
    cfg = _config(2)
    data = generate(cfg, episodes=60, steps=6, seed=0)
    both = value_prediction(cfg, data, 0)
    assert both['mixtures'] == 2
    states = np.asarray(both['states'])
    models, _ = fit_ensemble(cfg, data, 0)
    each = [objective_for(cfg, m, states, data.states, i).values(behaviour_actor(cfg), torch.as_tensor(states)).numpy()
            for i, m in enumerate(models)]
    assert not np.allclose(each[0], each[1])  # two different mixtures
    np.testing.assert_allclose(both['v_hat'], np.mean(each, axis=0), rtol=1e-10)
    np.testing.assert_allclose(value_prediction(_config(1), data, 0)['v_hat'], each[0], rtol=1e-10)


def test_gradcheck_reports_how_many_mixtures_it_averaged() -> None:
    torch.set_num_threads(1)
    cfg = _config(2)
    data = generate(cfg, episodes=60, steps=6, seed=0)
    two, one = gradcheck(cfg, data, 3, 0), gradcheck(_config(1), data, 3, 0)
    assert (two['mixtures'], one['mixtures']) == (2, 1)
    assert [p['params'] for p in two['policies']] == [p['params'] for p in one['policies']]  # same draws
    assert two['policies'][0]['grad_hat'] != one['policies'][0]['grad_hat']
    assert all(np.isfinite(p['angle_deg']) for p in two['policies'])
