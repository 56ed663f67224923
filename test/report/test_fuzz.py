"""The standing guarantee: seeded hostile inputs end in status 0 or one error line, never worse."""

from __future__ import annotations

from pathlib import Path

from poem_ros.cli.main import main
from poem_ros.report.fuzz import fuzz, make_cases, run_case
import pytest


@pytest.fixture(scope='module')
def result(tmp_path_factory) -> dict:
    """Return the outcome of 150 seeded cases (and the FIFO and device ones)."""
    return fuzz(tmp_path_factory.mktemp('fuzz'), 150, main, seed=0, deadline=300.0)


@pytest.mark.slow
def test_no_hostile_input_ends_in_a_traceback_a_hang_or_a_write_outside(result) -> None:
    assert result['failures'] == [], result['failures'][:5]
    assert result['counts'].get('refused', 0) > 50 and result['cases'] > 150


def test_fifos_and_devices_are_refused_without_waiting(tmp_path: Path) -> None:
    specials = [c for c in make_cases(tmp_path, 0) if c.kind == 'special']
    outcomes = [run_case(c, main, deadline=300.0) for c in specials]
    assert {o.status for o in outcomes} == {'refused'}, [(o.case.argv, o.detail) for o in outcomes]


def test_mutated_actor_onnx_and_npz_files_are_refused_or_answer_as_the_weights(
        tmp_path: Path) -> None:
    cases = [c for c in make_cases(tmp_path, 70, seed=3) if c.kind in ('onnx', 'npz')]
    outcomes = [run_case(c, main, deadline=300.0) for c in cases]
    assert len(cases) == 20
    bad = [(o.case.argv, o.status, o.detail) for o in outcomes if o.status not in ('ok',
                                                                                   'refused')]
    assert bad == []
    assert sum(o.status == 'refused' for o in outcomes) >= 10
