"""What `poem fit`'s --method, --components and --iterations change in a Setup."""

from __future__ import annotations

from typing import Any, TYPE_CHECKING

from poem_ros.errors import UsageError

if TYPE_CHECKING:
    from poem_ros.settings import Setup

__all__ = ['AUTO_COMPONENTS', 'DP_TRUNCATION', 'components_override', 'fit_overrides']

AUTO_COMPONENTS = (25, 50, 100, 200)
"""The k that ``--components auto`` chooses from by BIC."""

DP_TRUNCATION = 200
"""The truncation of the Dirichlet-process mixture of ``--components dp`` (it decides k below)."""


def components_override(text: str) -> dict[str, Any]:
    """
    Return the mixture section that ``--components`` stands for.

    N; a comma list to choose from by BIC; auto (BIC over :data:`AUTO_COMPONENTS`); dp (a
    Dirichlet-process mixture truncated at :data:`DP_TRUNCATION` decides k).
    """
    if text == 'dp':
        return {'components': [DP_TRUNCATION], 'select_k': 'dp'}
    auto = ','.join(map(str, AUTO_COMPONENTS))
    parts = [p.strip() for p in text.replace('auto', auto).lower().split(',') if p.strip()]
    try:
        if parts and all(p.isascii() and p.isdigit() for p in parts):
            return {'components': [int(p) for p in parts], 'select_k': 'bic'}
    except ValueError:  # more digits than Python converts (4300)
        pass
    raise UsageError(f'--components takes N, a comma list, auto or dp, got {text!r}')


def fit_overrides(setup: Setup, method: str | None = None, components: str | None = None,
                  iterations: int | None = None) -> Setup:
    """
    Return the Setup with a fit's overrides applied.

    The method first, so ``iterations`` lands on what that method counts: a d3rlpy baseline's
    baselines.steps, every other method's optimizer.iterations.
    """
    over: dict[str, Any] = {}
    if components:
        over['mixture'] = components_override(components)
    if method is not None:
        over['method'] = method
    if over:
        setup = setup.override(over)
    if iterations is not None:
        section, key = ('baselines', 'steps') if setup.offline_rl else ('optimizer', 'iterations')
        setup = setup.override({section: {key: iterations}})
    return setup
