"""The package's shape: no import circles, modules a reader can hold, late imports say why."""

from __future__ import annotations

from pathlib import Path

from poem_ros.house import area_edges, back_up, cycles, floors, module_cycles, read_package

from tiny_package import write_package

ROOT = Path(__file__).resolve().parents[1]

MAX_LINES = 600
"""The most lines a module of poem_ros may have."""


def test_a_circle_hidden_in_a_function_and_a_late_import_without_reason_are_found(
        tmp_path: Path) -> None:
    root = write_package(tmp_path, {
        '__init__.py': '',
        'core/__init__.py': '',
        'core/a.py': 'def f():\n    from poem_ros.learn import b\n    return b\n',
        'learn/__init__.py': '',
        'learn/b.py': 'from poem_ros.core import a\n\n\ndef g():\n'
                      '    # numpy: only for this\n    import numpy\n    return numpy\n',
        'learn/c.py': 'from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n'
                      '    from poem_ros.core import a\n',
    })
    modules = read_package(root)
    assert module_cycles(modules) == [['poem_ros.core.a', 'poem_ros.learn.b']]
    assert cycles(set(area_edges(modules))) == [['core', 'learn']]
    assert modules['poem_ros.core.a'].unexplained == [2]
    assert modules['poem_ros.learn.b'].unexplained == []
    assert modules['poem_ros.learn.b'].outside == [(6, 'numpy')]
    (only,) = modules['poem_ros.learn.c'].imports   # for annotations only: never run, but read
    assert only.typing_only and only.target == 'poem_ros.core.a'


def test_an_import_for_annotations_closes_a_circle_and_climbs_back_up(tmp_path: Path) -> None:
    root = write_package(tmp_path, {
        '__init__.py': '',
        'settings.py': 'from poem_ros.envs import sections\n',
        'envs/__init__.py': '',
        'envs/sections.py': '',
        'envs/base.py': 'from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n'
                        '    from poem_ros.settings import Setup\n',
        'envs/systems.py': 'from poem_ros.envs import base\n',
        'learn/__init__.py': '',
        'learn/run.py': 'from poem_ros import settings\nfrom poem_ros.envs import systems\n',
    })
    modules = read_package(root)
    assert module_cycles(modules) == []   # settings reads sections, not base: no module circle
    assert module_cycles(modules, typing=False) == []
    assert cycles(set(area_edges(modules))) == [['envs', 'settings']]
    assert cycles(set(area_edges(modules, typing=False))) == []
    assert floors(modules) == {'envs': 0, 'learn': 2, 'poem_ros': 0, 'settings': 1}
    (up,) = back_up(modules)
    assert (up.source, up.target, up.typing_only) == ('poem_ros.envs.base', 'poem_ros.settings',
                                                      True)


def test_no_import_circle_between_modules_or_sub_packages() -> None:
    modules = read_package(ROOT)
    assert module_cycles(modules) == []   # imports for annotations counted
    assert cycles(set(area_edges(modules))) == []
    assert cycles(set(area_edges(modules, typing=False))) == []


def test_no_import_climbs_back_up_a_floor_type_only_ones_counted() -> None:
    assert back_up(read_package(ROOT)) == []


def test_every_module_fits_on_a_readers_desk() -> None:
    long = {m.name: m.lines for m in read_package(ROOT).values() if m.lines > MAX_LINES}
    assert long == {}


def test_every_import_inside_a_function_says_why() -> None:
    unexplained = [f'{m.name}:{line}' for m in read_package(ROOT).values()
                   for line in m.unexplained]
    assert unexplained == []
