"""The learn builders' pieces take the sections they read: each built here without a Setup."""

from __future__ import annotations

import numpy as np
from poem_ros.core.model import fit_model
from poem_ros.core.settings import MixtureSettings, TransitionSettings
from poem_ros.envs.generators import generate
from poem_ros.envs.settings import (BehaviorSettings, DataSettings, EvaluateSettings,
                                    GradcheckSettings, InitialStateSettings, SystemSections,
                                    SystemSettings)
from poem_ros.envs.systems import make_system
from poem_ros.learn.averager import averager_dynamics, choose_dynamics, em_settings
from poem_ros.learn.objective import initial_states, member_objective
from poem_ros.settings import load_setup
import torch

LQR = {'system': {'name': 'lqr'}, 'gamma': 0.5, 'behavior': {'kind': 'noisy-linear'},
       'mixture': {'components': [4]},
       'initial_state': {'kind': 'uniform'}, 'averager': {'components': [3]}}


class _Sections:
    """The LQR's sections as plain objects: what a system and the generators read, no Setup."""

    system = SystemSettings(name='lqr')
    gamma = 0.5
    initial_state = InitialStateSettings(kind='uniform')
    data = DataSettings()
    evaluate = EvaluateSettings()
    gradcheck = GradcheckSettings()
    behavior = BehaviorSettings(kind='noisy-linear')


def test_the_averagers_dynamics_from_the_mixture_section_alone_equal_the_configured() -> None:
    setup = load_setup(None, overrides=LQR)
    data = generate(_Sections(), episodes=20, steps=10, seed=0)
    assert np.array_equal(data.states, generate(setup, episodes=20, steps=10, seed=0).states)
    system = make_system(_Sections())
    alone, why = choose_dynamics(system, system.state_map('auto'), MixtureSettings(), data, 0,
                                 (3,), 0.2, 'test')
    configured, _ = averager_dynamics(make_system(setup), setup, data, 0)
    for key, value in configured.gmr.mixture.to_numpy().items():
        np.testing.assert_array_equal(alone.gmr.mixture.to_numpy()[key], value)
    assert why['value'] == 3
    assert em_settings(MixtureSettings(), 7) == em_settings(setup.mixture, 7)


def test_mu0_and_one_members_objective_from_their_sections() -> None:
    system = make_system(SystemSections(system=SystemSettings(name='lqr'), initial_state=(
        InitialStateSettings(kind='fixed', value=(1.0, 2.0, 3.0, 4.0)))))
    np.testing.assert_array_equal(initial_states(system, None, 0), [[1.0, 2.0], [3.0, 4.0]])
    setup = load_setup(None, overrides=LQR)
    data = generate(setup, episodes=10, steps=10, seed=0)
    sm = make_system(setup).state_map('auto')
    model, _ = fit_model(data, sm, 0.5, setup.mixture, np.full(2, -np.inf), np.full(2, np.inf),
                         0, setup.qvalue)
    obj = member_objective(TransitionSettings(), 0.5, model, data.states[:4], data.states[:8], 0)
    assert obj.gamma == 0.5
    assert torch.equal(obj.initial_states, torch.as_tensor(data.states[:4]))
