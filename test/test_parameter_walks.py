"""Walking a parameter: handed on by name or called on, sections not followed, moves classified."""

from __future__ import annotations

from pathlib import Path

from poem_ros.parameter_walks import walk
import pytest

from tiny_package import write_package

SETTINGS = """
from poem_ros.learn import objective as obj


class Setup:
    def override(self, tree):
        return tree_of(self)


def tree_of(settings):
    return dict(settings)
"""

OBJECTIVE = """
from poem_ros.envs.systems import make_system


def build(setup, data):
    system = make_system(setup)
    system.evaluate(setup)
    return fit(data, cfg=setup), shape(setup.system)


def fit(data, cfg):
    return make_system(cfg)


def shape(section):
    return section
"""

SYSTEMS = """
class Pendulum:
    def evaluate(self, setup):
        return setup


class Arm:
    def evaluate(self, setup):
        return helper(setup)


def helper(reads):
    return reads


def make_system(reads):
    return Pendulum()
"""


FILES = {'__init__.py': '', 'settings.py': SETTINGS, 'learn/__init__.py': '',
         'learn/objective.py': OBJECTIVE, 'envs/__init__.py': '', 'envs/systems.py': SYSTEMS}
"""A tiny poem_ros: settings over learn over envs, as the real one is."""


def test_a_walk_reads_each_function_once_in_source_order_and_not_the_sections(
        tmp_path: Path) -> None:
    w = walk(write_package(tmp_path, FILES), 'learn/objective.py:build:setup')
    assert w.read == ['poem_ros.learn.objective:build', 'poem_ros.envs.systems:make_system',
                      'poem_ros.envs.systems:Pendulum.evaluate',
                      'poem_ros.envs.systems:Arm.evaluate', 'poem_ros.envs.systems:helper',
                      'poem_ros.learn.objective:fit']
    assert 'poem_ros.learn.objective:shape' not in w.read   # handed a section, not the setup
    assert w.counts() == {'stays': 3, 'climbs': 1, 'returns': 0, 'enters': 1}
    assert [s.kind for s in w.steps] == ['enters', 'stays', 'stays', 'stays', 'climbs']
    assert w.modules() == ['poem_ros.learn.objective', 'poem_ros.envs.systems']
    assert w.unresolved == []


def test_a_method_called_on_the_parameter_is_read_with_it_as_self(tmp_path: Path) -> None:
    w = walk(write_package(tmp_path, FILES), 'poem_ros.settings:Setup.override:self')
    assert w.read == ['poem_ros.settings:Setup.override', 'poem_ros.settings:tree_of']


def test_a_start_that_is_not_a_function_is_refused(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match='no function nothing'):
        walk(write_package(tmp_path, FILES), 'learn/objective.py:nothing:setup')


def test_the_whole_config_reaches_few_functions_from_the_averager_builder() -> None:
    w = walk(Path(__file__).resolve().parents[1], 'learn/averager.py:build_averager_problem:setup')
    assert len(w.read) <= 8 and w.counts()['returns'] == 0   # 16 read before issue 42


def test_every_call_reads_a_function_at_each_call_and_comes_back(tmp_path: Path) -> None:
    w = walk(write_package(tmp_path, FILES), 'learn/objective.py:build:setup', every_call=True)
    build, fit = 'poem_ros.learn.objective:build', 'poem_ros.learn.objective:fit'
    make, helper = 'poem_ros.envs.systems:make_system', 'poem_ros.envs.systems:helper'
    pend, arm = 'poem_ros.envs.systems:Pendulum.evaluate', 'poem_ros.envs.systems:Arm.evaluate'
    assert w.read == [build, make, build, pend, build, arm, helper, arm, build, fit, make, fit,
                      build]
    assert w.functions() == [build, make, pend, arm, helper, fit]
    # each way back to learn climbs (learn is above envs); each later way down to envs returns
    assert w.counts() == {'stays': 4, 'climbs': 4, 'returns': 3, 'enters': 1}
    assert walk(tmp_path, 'learn/objective.py:build:setup').counts()['returns'] == 0
