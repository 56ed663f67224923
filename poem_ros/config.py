"""One configuration for the sim, the learner and `poem`: ROS parameter-file YAML with defaults.

The file's shared section ``/**: ros__parameters:`` (and, for a node, its own section) is merged
over :data:`DEFAULTS`. Every key has a default; an unknown key is an error that names the valid
ones; a value whose type differs from its default's is an error too (ROS is as strict).
"""

from __future__ import annotations

import copy
import math
from pathlib import Path
from typing import Any

import yaml

__all__ = ['ConfigError', 'DEFAULTS', 'METHODS', 'ESTIMATORS', 'OFFLINE_RL', 'load_config', 'merge', 'flatten',
           'unflatten', 'dump_config', 'system_dims', 'resolve', 'dump_parameters', 'packaged_config']


class ConfigError(ValueError):
    """A config file that cannot be read or holds unknown or ill-typed keys."""


PI = math.pi

ESTIMATORS = ('poem', 'nopg', 'semi')
"""Estimators behind the one optimiser: POEM's mixture, NOPG's kernels, the mixture with a semi-gradient."""

OFFLINE_RL = ('td3bc', 'iql', 'cql', 'bc')
"""d3rlpy's TD3PlusBC, IQL, CQL (continuous) and BC with their defaults (the optional extra `baselines`)."""

METHODS = ESTIMATORS + OFFLINE_RL
"""Every value of the config's ``method`` (and of ``poem fit --method`` / ``poem compare --methods``)."""

DEFAULTS: dict[str, Any] = {
    'system': {
        'name': 'pendulum',
        'dt': 0.05,
        'g': 10.0,
        'm': 1.0,
        'l': 1.0,
        'max_torque': 2.0,
        'max_speed': 8.0,
        'state_dim': 2,
        'action_dim': 2,
        'A': [1.2, 0.0, 0.0, 1.1],
        'B': [1.0, 0.0, 0.0, 1.0],
        'Q': [0.4, 0.0, 0.0, 0.8],
        'R': [1.0, 0.0, 0.0, 1.0],
        'episode_steps': 200,
    },
    'gamma': 0.98,
    'method': 'poem',
    'initial_state': {
        'kind': 'fixed',
        'value': [PI, 0.0],
        'low': [-1.0, -1.0],
        'high': [1.0, 1.0],
    },
    'behavior': {
        'kind': 'random',
        'gain': [-1.2, 0.0, 0.0, -1.1],
        'noise_std': 0.3,
        'seed': 0,
        'levels': 3,
    },
    'data': {
        'grid': [50, 50, 3],
        'episodes': 80,
        'steps': 200,
        'initial_low': [-PI, -1.0],
        'initial_high': [PI, 1.0],
        'seed': 0,
    },
    'mixture': {
        'components': [100],
        'select_k': 'bic',
        'covariance': 'block',
        'representation': 'auto',
        'ridge': 1.0e-6,
        'tol': 1.0e-5,
        'max_iter': 300,
        'kmeans_init': 1,
        'action_floor': 'auto',
        'dequantize': True,
        'reward_experts': 'linear',
    },
    'qvalue': {
        'kind': 'auto',
        'iterations': 30,
    },
    'transition': {
        'integral': 'unscented',
        'samples': 2000,
        'support': 2000,
    },
    'nopg': {
        'state_bandwidth_factor': 1.0,
        'action_bandwidth_factor': 50.0,
        'cv_bandwidths': 30,
        'cv_folds': 5,
        'cv_max_samples': 2000,
        'sparse_k': 0,
        'chunk': 1024,
    },
    'baselines': {
        'steps': 15000,
        'steps_per_epoch': 1000,
    },
    'guard': {
        'holdout_fraction': 0.2,
        'eval_every': 25,
        'ensemble': 1,
        'ensemble_data': 'seeds',
        'pessimism': 0.0,
        'density_weight': 0.0,
        'density_quantile': 0.05,
    },
    'policy': {
        'kind': 'mlp',
        'hidden': [50],
        'activation': 'relu',
        'gain_structure': 'diagonal',
        'init_gain': [],
    },
    'optimizer': {
        'lr': 0.003,
        'iterations': 600,
        'seed': 0,
        'checkpoint_every': 50,
    },
    'evaluate': {
        'steps': 500,
        'gym_episodes': 20,
        'gym_steps': 200,
        'value_grid': 11,
        'value_horizon': 300,
    },
    'gradcheck': {
        'gain_mean': [-1.2, -1.1],
        'gain_std': [0.3, 0.3],
        'policies': 40,
        'fd_eps': 1.0e-4,
        'rollout_steps': 100,
    },
    'topics': {
        'namespace': '',
        'joint_states': 'joint_states',
        'commands': 'effort_controller/commands',
        'reward': 'reward',
        'episode': 'episode',
        'joints': [],
        'reward_function': 'auto',
    },
    'sim': {
        'mode': 'realtime',
        'clock': 'wall',
        'publish_clock': False,
        'episodes': 0,
        'seed': 0,
        'lockstep_timeout': 1.0,
        'min_subscribers': 1,
        'start_timeout': 0.0,
        'terminate_above': 0.0,
        'transition_log': '',
    },
    'recorder': {
        'out': 'bags',
        'storage': 'mcap',
        'compression': 'none',
        'split_size_mb': 0.0,
        'split_duration_s': 0.0,
        'queue_depth': 1000,
        'report_every_s': 10.0,
        'log_time': 'source',
    },
    'learner': {
        'bags': [],
        'bag_dir': '',
        'out_dir': 'runs',
        'seed': 0,
        'learn_on_start': True,
    },
    'policy_server': {
        'actor': '',
        'policy_topic': '/learner/policy',
        'stale_after': 0.5,
        'report_every_s': 5.0,
    },
}

_LIST_ALTERNATIVE = {('mixture', 'components')}
_ANY_TYPE = {('mixture', 'action_floor')}


def packaged_config(name: str) -> Path:
    """A config file shipped with the package: share/poem_ros/config (colcon) or the source tree's."""
    try:
        from ament_index_python.packages import get_package_share_directory
        share = Path(get_package_share_directory('poem_ros')) / 'config' / name
        if share.is_file():
            return share
    except (ImportError, LookupError, ValueError, OSError):
        pass
    return Path(__file__).resolve().parents[1] / 'config' / name


def system_dims(cfg: dict[str, Any]) -> tuple[int, int]:
    """(state_dim, action_dim) of the configured system."""
    if cfg['system']['name'] == 'pendulum':
        return 2, 1
    return int(cfg['system']['state_dim']), int(cfg['system']['action_dim'])


def flatten(tree: dict[str, Any], prefix: str = '') -> dict[str, Any]:
    """Nested dict to dotted keys, as ROS parameters name them."""
    out: dict[str, Any] = {}
    for key, value in tree.items():
        name = f'{prefix}{key}'
        if isinstance(value, dict):
            out.update(flatten(value, name + '.'))
        else:
            out[name] = value
    return out


def unflatten(flat: dict[str, Any]) -> dict[str, Any]:
    """Dotted keys back to a nested dict."""
    tree: dict[str, Any] = {}
    for name, value in flat.items():
        node = tree
        *parents, leaf = name.split('.')
        for p in parents:
            node = node.setdefault(p, {})
        node[leaf] = value
    return tree


def _check_type(path: tuple[str, ...], value: Any, default: Any) -> Any:
    """Coerce a value towards its default's type, or raise naming the key."""
    name = '.'.join(path)
    if path in _ANY_TYPE:
        return value
    if path in _LIST_ALTERNATIVE and isinstance(value, int) and not isinstance(value, bool):
        return [value]
    if isinstance(default, bool):
        if not isinstance(value, bool):
            raise ConfigError(f"config key '{name}' must be true or false, got {value!r}")
        return value
    if isinstance(default, float):
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(f"config key '{name}' must be a number, got {value!r}")
        return float(value)
    if isinstance(default, int):
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"config key '{name}' must be an integer, got {value!r}")
        return value
    if isinstance(default, str):
        if not isinstance(value, str):
            raise ConfigError(f"config key '{name}' must be a string, got {value!r}")
        return value
    if isinstance(default, list):
        if not isinstance(value, list):
            raise ConfigError(f"config key '{name}' must be a list, got {value!r}")
        kinds = {type(x) for x in default}
        if float in kinds:
            if not all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in value):
                raise ConfigError(f"config key '{name}' must be a list of numbers, got {value!r}")
            return [float(x) for x in value]
        if int in kinds and not all(isinstance(x, int) and not isinstance(x, bool) for x in value):
            raise ConfigError(f"config key '{name}' must be a list of integers, got {value!r}")
        return list(value)
    return value


def merge(base: dict[str, Any], override: dict[str, Any], path: tuple[str, ...] = ()) -> dict[str, Any]:
    """Merge ``override`` into a copy of ``base``; unknown keys raise with the valid ones named."""
    out = copy.deepcopy(base)
    for key, value in (override or {}).items():
        here = (*path, str(key))
        if key not in base:
            where = '.'.join(path) or 'top level'
            valid = ', '.join(sorted(str(k) for k in base))
            raise ConfigError(f"unknown config key '{'.'.join(here)}' ({where} takes: {valid})")
        if isinstance(base[key], dict):
            if not isinstance(value, dict):
                raise ConfigError(f"config key '{'.'.join(here)}' must be a mapping")
            out[key] = merge(base[key], value, here)
        else:
            out[key] = _check_type(here, value, base[key])
    return out


def _parameters_of(doc: dict[str, Any], node: str | None) -> dict[str, Any]:
    """The ``ros__parameters`` that apply to ``node`` (the ``/**`` section, then the node's own)."""
    params: dict[str, Any] = {}
    for section in ('/**', node):
        if section is None or section not in doc:
            continue
        body = doc[section]
        if not isinstance(body, dict) or 'ros__parameters' not in body:
            raise ConfigError(f"section '{section}' has no ros__parameters")
        flat = flatten(body['ros__parameters'] or {})
        params.update(flat)
    return unflatten(params)


def resolve(tree: dict[str, Any]) -> dict[str, Any]:
    """A full, validated config from a (partial) nested tree, e.g. a node's ROS parameters."""
    cfg = merge(DEFAULTS, tree)
    _validate(cfg)
    return cfg


def load_config(path: str | Path | None = None, node: str | None = None,
                overrides: dict[str, Any] | None = None) -> dict[str, Any]:
    """Read a parameter file (or none) and return the full, validated config tree."""
    tree: dict[str, Any] = {}
    if path is not None:
        p = Path(path)
        if not p.is_file():
            raise ConfigError(f'config file not found: {p}')
        try:
            doc = yaml.safe_load(p.read_text()) or {}
        except yaml.YAMLError as exc:
            raise ConfigError(f'config file {p} is not valid YAML: {exc}') from None
        if not isinstance(doc, dict):
            raise ConfigError(f'config file {p} must be a mapping of node names to ros__parameters')
        if '/**' not in doc and (node is None or node not in doc):
            raise ConfigError(f"config file {p} has no '/**: ros__parameters:' section")
        tree = _parameters_of(doc, node)
    cfg = merge(DEFAULTS, tree)
    if overrides:
        cfg = merge(cfg, overrides)
    _validate(cfg)
    return cfg


def _validate(cfg: dict[str, Any]) -> None:
    """Cross-key checks that a type check cannot make."""
    sysc = cfg['system']
    if sysc['name'] not in ('pendulum', 'lqr'):
        raise ConfigError(f"system.name must be pendulum or lqr, got {sysc['name']!r}")
    if not 0.0 <= cfg['gamma'] < 1.0:
        raise ConfigError(f"gamma must lie in [0, 1), got {cfg['gamma']}")
    ds, da = system_dims(cfg)
    if sysc['name'] == 'lqr':
        for key, size in (('A', ds * ds), ('B', ds * da), ('Q', ds * ds), ('R', da * da)):
            if len(sysc[key]) != size:
                raise ConfigError(f'system.{key} needs {size} numbers (row-major), got {len(sysc[key])}')
    init = cfg['initial_state']
    if init['kind'] not in ('fixed', 'uniform', 'data'):
        raise ConfigError(f"initial_state.kind must be fixed, uniform or data, got {init['kind']!r}")
    if init['kind'] == 'fixed' and len(init['value']) % ds:
        raise ConfigError(f'initial_state.value needs a multiple of {ds} numbers, got {len(init["value"])}')
    if init['kind'] == 'uniform' and (len(init['low']) != ds or len(init['high']) != ds):
        raise ConfigError(f'initial_state.low and .high need {ds} numbers each')
    beh = cfg['behavior']
    if beh['kind'] not in ('random', 'noisy-linear', 'energy', 'zero', 'sweep'):
        raise ConfigError(f"behavior.kind must be random, noisy-linear, energy, zero or sweep, got {beh['kind']!r}")
    if beh['levels'] < 1:
        raise ConfigError('behavior.levels must be at least 1')
    if beh['kind'] == 'noisy-linear' and len(beh['gain']) != ds * da:
        raise ConfigError(f'behavior.gain needs {ds * da} numbers (action_dim x state_dim), got {len(beh["gain"])}')
    comps = cfg['mixture']['components']
    if not comps or any(c < 1 for c in comps):
        raise ConfigError('mixture.components must be a positive integer or a list of them')
    if cfg['mixture']['select_k'] not in ('bic', 'dp'):
        raise ConfigError("mixture.select_k must be 'bic' (the lowest BIC of the components list) or 'dp' "
                          "(a Dirichlet process truncated at the list's largest k)")
    if cfg['mixture']['covariance'] not in ('block', 'full'):
        raise ConfigError("mixture.covariance must be 'block' or 'full'")
    if cfg['mixture']['reward_experts'] not in ('linear', 'state', 'constant'):
        raise ConfigError("mixture.reward_experts must be 'linear' (GMR's Σ^{x,r} slopes), 'state' (slopes in "
                          "φ(s) only, flat in the action) or 'constant' (component mean rewards only)")
    if cfg['method'] not in METHODS:
        raise ConfigError(f"method must be one of {', '.join(METHODS)}, got {cfg['method']!r}")
    steps, per_epoch = cfg['baselines']['steps'], cfg['baselines']['steps_per_epoch']
    if steps < 1 or per_epoch < 1:
        raise ConfigError('baselines.steps and baselines.steps_per_epoch must be at least 1')
    if steps > per_epoch and steps % per_epoch:
        raise ConfigError(f'baselines.steps ({steps}) must be a multiple of baselines.steps_per_epoch ({per_epoch})')
    if cfg['nopg']['cv_folds'] < 2 or cfg['nopg']['cv_bandwidths'] < 2:
        raise ConfigError('nopg.cv_folds and nopg.cv_bandwidths must be at least 2')
    if cfg['policy']['kind'] not in ('mlp', 'linear'):
        raise ConfigError("policy.kind must be 'mlp' or 'linear'")
    if cfg['guard']['ensemble_data'] not in ('seeds', 'bootstrap'):
        raise ConfigError("guard.ensemble_data must be 'seeds' (every member fits all the data from its own seed) or "
                          "'bootstrap' (every member fits its own resample of the episodes, with replacement)")
    if not 0.0 <= cfg['guard']['holdout_fraction'] < 0.9:
        raise ConfigError('guard.holdout_fraction must lie in [0, 0.9)')
    _validate_nodes(cfg)


def _validate_nodes(cfg: dict[str, Any]) -> None:
    """Checks of the node groups (sim, recorder, learner, policy_server)."""
    sim = cfg['sim']
    if sim['mode'] not in ('realtime', 'lockstep'):
        raise ConfigError(f"sim.mode must be realtime or lockstep, got {sim['mode']!r}")
    if sim['clock'] not in ('wall', 'ros'):
        raise ConfigError(f"sim.clock must be wall or ros, got {sim['clock']!r}")
    if sim['episodes'] < 0 or sim['min_subscribers'] < 0 or cfg['system']['episode_steps'] < 1:
        raise ConfigError('sim.episodes and sim.min_subscribers must be >= 0, system.episode_steps >= 1')
    if sim['lockstep_timeout'] <= 0.0:
        raise ConfigError('sim.lockstep_timeout must be positive (seconds)')
    rec = cfg['recorder']
    if rec['storage'] not in ('mcap', 'sqlite3'):
        raise ConfigError(f"recorder.storage must be mcap or sqlite3, got {rec['storage']!r}")
    if rec['compression'] not in ('none', 'file', 'message', 'storage'):
        raise ConfigError(f"recorder.compression must be none, file, message or storage, got {rec['compression']!r}")
    if rec['log_time'] not in ('source', 'received'):
        raise ConfigError(f"recorder.log_time must be source or received, got {rec['log_time']!r}")
    if rec['queue_depth'] < 1:
        raise ConfigError('recorder.queue_depth must be at least 1')
    if cfg['policy_server']['stale_after'] <= 0.0:
        raise ConfigError('policy_server.stale_after must be positive (seconds)')


def dump_parameters(cfg: dict[str, Any]) -> str:
    """The config as a ROS parameter file (``--params-file``): :func:`dump_config` without empty
    lists, which ROS cannot type; each dropped key must hold its default, so nothing changes."""
    flat, defaults = flatten(cfg), flatten(DEFAULTS)
    empty = [k for k, v in flat.items() if isinstance(v, list) and not v]
    changed = [k for k in empty if defaults.get(k) != []]
    if changed:
        raise ConfigError(f'config key(s) {", ".join(changed)} are empty lists: ROS parameters cannot hold '
                          'an empty list, so they cannot be passed to a node')
    tree = unflatten({k: v for k, v in flat.items() if k not in empty})
    return yaml.safe_dump({'/**': {'ros__parameters': tree}}, sort_keys=False)


def dump_config(cfg: dict[str, Any]) -> str:
    """The resolved config as a parameter file that :func:`load_config` reads back identically."""
    return yaml.safe_dump({'/**': {'ros__parameters': cfg}}, sort_keys=False)
