"""Cross-key checks of the config: methods, baselines' step counts, how k is chosen; every shipped file loads."""

from __future__ import annotations

from pathlib import Path

import pytest

from poem_ros.config import METHODS, ConfigError, load_config

SHIPPED = sorted((Path(__file__).resolve().parents[1] / 'config').glob('*.yaml'))


@pytest.mark.parametrize('path', SHIPPED, ids=[p.name for p in SHIPPED])
def test_every_shipped_config_loads(path: Path) -> None:
    assert load_config(path)['system']['name'] in ('pendulum', 'lqr')


@pytest.mark.parametrize('method', METHODS)
def test_every_method_is_accepted(method: str) -> None:
    assert load_config(None, overrides={'method': method})['method'] == method


@pytest.mark.parametrize('over, fragment', [
    ({'method': 'sac'}, 'method must be one of poem, nopg, semi, td3bc, iql, cql, bc'),
    ({'baselines': {'steps': 1500, 'steps_per_epoch': 1000}}, 'must be a multiple of baselines.steps_per_epoch'),
    ({'baselines': {'steps': 0}}, 'at least 1'),
    ({'mixture': {'select_k': 'aic'}}, "mixture.select_k must be 'bic'"),
    ({'mixture': {'reward_experts': 'quadratic'}}, "mixture.reward_experts must be 'linear'"),
    ({'guard': {'ensemble_data': 'jackknife'}}, "guard.ensemble_data must be 'seeds'"),
])
def test_inconsistent_settings_are_refused(over: dict, fragment: str) -> None:
    with pytest.raises(ConfigError, match=fragment.replace('.', r'\.').replace('(', r'\(')):
        load_config(None, overrides=over)


def test_fewer_baseline_steps_than_an_epoch_is_one_short_epoch() -> None:
    assert load_config(None, overrides={'baselines': {'steps': 20}})['baselines'] == {'steps': 20,
                                                                                      'steps_per_epoch': 1000}
