"""`poem fit`'s --method, --components and --iterations as changes to a Setup."""

from __future__ import annotations

from poem_ros.cli.fit_overrides import components_override, fit_overrides
from poem_ros.errors import UsageError
from poem_ros.settings import load_setup
import pytest


def test_components_stand_for_a_number_a_list_auto_or_a_dirichlet_process() -> None:
    assert components_override('7') == {'components': [7], 'select_k': 'bic'}
    assert components_override('3, 5') == {'components': [3, 5], 'select_k': 'bic'}
    assert components_override('auto') == {'components': [25, 50, 100, 200], 'select_k': 'bic'}
    assert components_override('dp') == {'components': [200], 'select_k': 'dp'}
    for bad in ('', 'x', '-3', '4.5', '9' * 5000):
        with pytest.raises(UsageError, match='--components takes N'):
            components_override(bad)


def test_iterations_land_on_what_the_method_counts() -> None:
    base = load_setup(None)
    poem = fit_overrides(base, 'poem', '4', 3)
    assert poem.method == 'poem' and poem.optimizer.iterations == 3
    assert tuple(poem.mixture.components) == (4,)
    bc = fit_overrides(base, 'bc', None, 5)
    assert bc.baselines.steps == 5 and bc.optimizer.iterations == base.optimizer.iterations
    assert fit_overrides(base) == base
