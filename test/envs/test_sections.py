"""
A system is built once from the sections it reads, and answers without the setup (issue 42).

No Setup is built here except to show that one gives the same system as its sections.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from poem_ros.envs.base import System
from poem_ros.envs.behaviours import behaviour_policy
from poem_ros.envs.generators import generate
from poem_ros.envs.lqr import LQRParams
from poem_ros.envs.settings import (BehaviorSettings, DataSettings, EvaluateSettings,
                                    InitialStateSettings, SystemSections, SystemSettings)
from poem_ros.envs.simulator import EpisodeSim
from poem_ros.envs.systems import lqr_system, make_system, pendulum_system
from poem_ros.house import read_package
from poem_ros.settings import load_setup

ROOT = Path(__file__).resolve().parents[2]
LQR_YAML = ROOT / 'config' / 'lqr.yaml'


def test_the_sections_default_to_a_setups() -> None:
    assert SystemSections() == SystemSections.of(load_setup(None))


def test_an_lqr_built_from_its_sections_alone_judges_as_the_configured_one() -> None:
    setup = load_setup(LQR_YAML)
    sections = SystemSections(system=setup.system, gamma=setup.gamma,
                              initial_state=setup.initial_state)
    alone, configured = make_system(sections), make_system(setup)
    gain = lambda x: -0.5 * x  # noqa: E731
    assert alone.score() == configured.score() == 'J_true'
    assert alone.evaluate(gain) == configured.evaluate(gain)
    np.testing.assert_array_equal(alone.start_box()[0], configured.start_box()[0])
    direct = lqr_system(LQRParams.from_config(setup.system), sections)
    assert direct.evaluate(gain) == alone.evaluate(gain)


def test_a_pendulum_answers_from_the_evaluate_section_it_was_built_with() -> None:
    system = pendulum_system(sections=SystemSections(
        evaluate=EvaluateSettings(steps=20, gym_episodes=1, gym_steps=5)))
    figures = system.evaluate(lambda s: np.zeros((len(s), 1)))
    assert system.score() == 'hanging_down_20'
    assert set(figures) == {'hanging_down_20', 'gym_mean_5'}
    assert system.judged_episodes()[1] == 20


def test_a_behaviour_and_generated_data_come_from_sections_alone() -> None:
    class Sections:
        """Only what the generators read: the system's sections and the behaviour's."""

        system = SystemSettings(name='lqr')
        gamma = 0.5
        initial_state = InitialStateSettings(kind='uniform', low=(-0.5, -0.5), high=(0.5, 0.5))
        data = DataSettings()
        evaluate = EvaluateSettings()
        gradcheck = SystemSections().gradcheck
        behavior = BehaviorSettings(kind='random', noise_std=0.2)

    data = generate(Sections(), episodes=3, steps=4, seed=1)
    assert len(data) == 12 and np.all(np.abs(data.states[data.episodes == 0][0]) <= 0.5)
    system = make_system(Sections())
    zero = behaviour_policy(BehaviorSettings(kind='zero'), system, np.random.default_rng(0))
    np.testing.assert_array_equal(zero(np.ones((2, 2))), np.zeros((2, 2)))


def test_the_sim_runs_a_system_it_is_handed() -> None:
    system = pendulum_system(sections=SystemSections(
        system=SystemSettings(episode_steps=2),
        initial_state=InitialStateSettings(kind='fixed', value=(np.pi, 0.0))))
    sim = EpisodeSim(system, seed=0, terminate_above=0.0)
    assert sim.steps_per_episode == 2 and sim.system is system


def test_the_interface_knows_no_system() -> None:
    modules = read_package(ROOT)
    base = {i.target for i in modules['poem_ros.envs.base'].imports}
    assert base <= {'poem_ros.envs.settings', 'poem_ros.errors', 'poem_ros.core.dataset',
                    'poem_ros.core.representation'}
    expert = {i.target for i in modules['poem_ros.envs.mujoco_expert'].imports}
    assert 'poem_ros.envs.mujoco_system' not in expert
    assert System.__module__ == 'poem_ros.envs.base'
