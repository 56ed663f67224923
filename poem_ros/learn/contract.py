"""
The deployment contract of a run's actor: what a node outside this package needs to serve it.

An ``actor.onnx`` maps raw states to physical actions; the contract says which entries those are
(the JointState joints and fields of each state entry, the command order of each action), the
action box, the period the actor was learned at and the hashes of the run's files it was exported
from. It rides in the ONNX model's ``metadata_props`` (:meth:`Contract.to_metadata`): the whole
contract as canonical JSON under ``poem_ros.contract``, and beside it plain keys a C++ node reads
without a JSON parser. An unbounded side of the action box (the LQR's) is ``null`` in the JSON,
which has no infinity, and ``inf``/``-inf`` in the plain keys (what ``strtod`` reads). A contract
read back (:meth:`Contract.from_metadata`) is untrusted input: every field is checked, and the
plain keys must say what the JSON says. ROS-free; no onnx import.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import asdict, dataclass, field
import json
import math
import re
from typing import Any, TYPE_CHECKING

from poem_ros.bags.layout import command_joints, state_spec, StateSpec
from poem_ros.envs.systems import make_system
from poem_ros.errors import RunError

if TYPE_CHECKING:
    from poem_ros.bags.sections import ReadsBagSections

__all__ = ['CONTRACT_VERSION', 'CONTRACT_KEY', 'Contract', 'contract_of', 'state_names']

CONTRACT_VERSION = 1
CONTRACT_KEY = 'poem_ros.contract'
"""The metadata key holding the whole contract as canonical JSON."""
MAX_ENTRIES = 4096
MAX_NAME = 128
MAX_JSON = 1 << 20
FIELDS = ('position', 'velocity', 'effort')
_HEX64 = re.compile(r'[0-9a-f]{64}')
_FILE = re.compile(r'[A-Za-z0-9_.-]{1,128}')
_KEYS = ('version', 'joints', 'state_fields', 'state_layout', 'angles', 'actions', 'action_low',
         'action_high', 'dt', 'config_sha256', 'files', 'dtype')


def state_names(spec: StateSpec) -> list[str]:
    """
    Return one name per raw state entry, ``joint.field``, in state order.

    Each field over every joint (fields outer, joints inner), as
    :func:`~poem_ros.bags.layout.state_from_joint_state` builds the state.
    """
    return [f'{joint}.{f}' for f in spec.fields for joint in spec.joints]


def _fail(what: str) -> RunError:
    """Return the RunError of a contract that is not what it claims, ``what`` naming the field."""
    return RunError(f'deployment contract: {what}'[:300])


def _names(value: Any, what: str) -> tuple[str, ...]:
    """Return ``value`` as names: a list of distinct, short, comma-free, printable strings."""
    if not isinstance(value, (list, tuple)) or not 1 <= len(value) <= MAX_ENTRIES:
        raise _fail(f'{what} must be a list of 1 to {MAX_ENTRIES} names')
    for name in value:
        if not (isinstance(name, str) and 1 <= len(name) <= MAX_NAME and name.isprintable()
                and ',' not in name):
            raise _fail(f'{what} holds {str(name)[:80]!r}, not a printable name of 1 to'
                        f' {MAX_NAME} characters without a comma')
    if len(set(value)) != len(value):
        raise _fail(f'{what} names an entry twice')
    return tuple(value)


def _bounds(value: Any, what: str, missing: float) -> tuple[float, ...]:
    """Return ``value`` as numbers, ``missing`` (±inf) where it holds None (an unbounded side)."""
    if not isinstance(value, (list, tuple)) or not 1 <= len(value) <= MAX_ENTRIES:
        raise _fail(f'{what} must be a list of 1 to {MAX_ENTRIES} numbers')
    out = []
    for x in value:
        if x is None or x == missing:
            out.append(missing)
        elif isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x):
            out.append(float(x))
        else:
            raise _fail(f'{what} holds {str(x)[:40]!r}, not a finite number (or null: unbounded)')
    return tuple(out)


def _sha(value: Any, what: str, empty: bool = False) -> str:
    """Return ``value`` if it is a lowercase SHA-256 hex digest (or '' where ``empty``)."""
    if isinstance(value, str) and (_HEX64.fullmatch(value) or (empty and value == '')):
        return value
    raise _fail(f'{what} is {str(value)[:80]!r}, not a SHA-256 (64 lowercase hex digits)')


def _number(x: float) -> str:
    """Return a float as the shortest text that reads back exactly (``inf``, ``-inf`` included)."""
    return repr(float(x))


@dataclass(frozen=True)
class Contract:
    """
    What an ``actor.onnx`` takes and answers, and what it was exported from.

    ``state_layout`` names each state entry ``joint.field`` (each field over every joint);
    ``angles`` are the state entries that are unbounded angles; ``actions`` the command order (the
    joints where there is one actuator per joint, else the system's action names: a MuJoCo
    model's actuators, ``actuator_0`` ... elsewhere); ``action_low`` / ``action_high`` the action
    box, ±inf on an unbounded side; ``dt`` the period in seconds the
    actor was learned at; ``config_sha256`` the SHA-256 of the run's config.yaml ('' where the run
    has none); ``files`` the SHA-256 of the run's files the ONNX model was exported from. Checked
    when built: a contract that exists is consistent.
    """

    joints: tuple[str, ...]
    state_fields: tuple[str, ...]
    state_layout: tuple[str, ...]
    angles: tuple[int, ...]
    actions: tuple[str, ...]
    action_low: tuple[float, ...]
    action_high: tuple[float, ...]
    dt: float
    config_sha256: str
    files: dict[str, str] = field(default_factory=dict)
    dtype: str = 'float64'

    def __post_init__(self) -> None:
        """Refuse an inconsistent contract with a RunError naming the field."""
        _names(self.joints, 'joints')
        fields = _names(self.state_fields, 'state_fields')
        if any(f not in FIELDS for f in fields):
            raise _fail(f'state_fields {list(fields)} must be among {list(FIELDS)}')
        layout = _names(self.state_layout, 'state_layout')
        want = [f'{j}.{f}' for f in fields for j in self.joints]
        if list(layout) != want:
            raise _fail(f'state_layout has {len(layout)} entries, not each of state_fields over'
                        f' every joint ({len(want)}: {", ".join(want)[:120]})')
        self._check_angles(len(layout))
        da = len(_names(self.actions, 'actions'))
        low = _bounds(self.action_low, 'action_low', -math.inf)
        high = _bounds(self.action_high, 'action_high', math.inf)
        if not len(low) == len(high) == da:
            raise _fail(f'action_low ({len(low)}) and action_high ({len(high)}) need one bound'
                        f' per action ({da})')
        if any(lo >= hi for lo, hi in zip(low, high)):
            raise _fail('action_low must lie below action_high for every action')
        if isinstance(self.dt, bool) or not isinstance(self.dt, (int, float)) or not (
                math.isfinite(self.dt) and self.dt > 0):
            raise _fail(f'dt is {str(self.dt)[:40]!r}, not a finite period above 0 s')
        _sha(self.config_sha256, 'config_sha256', empty=True)
        self._check_files()
        if self.dtype != 'float64':
            raise _fail(f'dtype is {str(self.dtype)[:40]!r}; only float64 actors exist')

    def _check_angles(self, ds: int) -> None:
        """Refuse angles that are not distinct state indices."""
        a = self.angles
        if not isinstance(a, (list, tuple)) or not all(
                isinstance(i, int) and not isinstance(i, bool) and 0 <= i < ds for i in a
        ) or len(set(a)) != len(a):
            raise _fail(f'angles {str(a)[:80]} must be distinct state indices from 0 to {ds - 1}')

    def _check_files(self) -> None:
        """Refuse ``files`` that are not file names with SHA-256s."""
        if not isinstance(self.files, dict) or len(self.files) > MAX_ENTRIES:
            raise _fail(f'files must map at most {MAX_ENTRIES} file names to SHA-256s')
        for name, sha in self.files.items():
            if not (isinstance(name, str) and _FILE.fullmatch(name) and name not in ('.', '..')):
                raise _fail(f'files names {str(name)[:80]!r}, not a file name')
            _sha(sha, f'files[{name!r}]')

    @property
    def state_dim(self) -> int:
        """Length of the raw state vector."""
        return len(self.state_layout)

    @property
    def action_dim(self) -> int:
        """Length of the action vector."""
        return len(self.actions)

    def to_json(self) -> str:
        """Return the contract as canonical JSON (sorted keys, no spaces; null: unbounded)."""
        tree = asdict(self)
        tree['version'] = CONTRACT_VERSION
        tree['angles'] = list(self.angles)
        for key in ('action_low', 'action_high'):
            tree[key] = [x if math.isfinite(x) else None for x in tree[key]]
        return json.dumps(tree, sort_keys=True, separators=(',', ':'), allow_nan=False)

    def to_metadata(self) -> dict[str, str]:
        """
        Return the ONNX ``metadata_props``: the JSON contract and the plain keys beside it.

        Plain keys for a node without a JSON parser: names comma-separated, numbers as the
        shortest text that reads back (``inf``/``-inf`` for an unbounded side).
        """
        return {
            CONTRACT_KEY: self.to_json(),
            'contract_version': str(CONTRACT_VERSION),
            'dt': _number(self.dt),
            'joints': ','.join(self.joints),
            'state_layout': ','.join(self.state_layout),
            'actions': ','.join(self.actions),
            'action_low': ','.join(map(_number, self.action_low)),
            'action_high': ','.join(map(_number, self.action_high)),
            'config_sha256': self.config_sha256,
            'dtype': self.dtype,
            'input': 'state',
            'output': 'action',
        }

    @classmethod
    def from_metadata(cls, props: Mapping[str, str]) -> Contract:
        """
        Return the contract an ONNX model's metadata holds, every field checked.

        The metadata is untrusted: RunError naming what is wrong (a missing key, JSON that is not
        a contract of this version, inconsistent sizes, a bad hash, plain keys that disagree with
        the JSON).
        """
        text = props.get(CONTRACT_KEY)
        if not isinstance(text, str):
            raise _fail(f'the model metadata has no {CONTRACT_KEY} (not exported by poem_ros)')
        if len(text.encode('utf-8', 'replace')) > MAX_JSON:
            raise _fail(f'{CONTRACT_KEY} is larger than {MAX_JSON} bytes')
        try:
            tree = json.loads(text, parse_constant=_no_constant)
        except (ValueError, RecursionError) as exc:
            raise _fail(f'{CONTRACT_KEY} is not JSON: {exc}') from None
        contract = cls._from_tree(tree)
        for key, value in contract.to_metadata().items():
            if key != CONTRACT_KEY and props.get(key) != value:
                raise _fail(f'metadata key {key!r} is {str(props.get(key))[:60]!r}, not what'
                            f' {CONTRACT_KEY} says ({value[:60]!r})')
        return contract

    @classmethod
    def _from_tree(cls, tree: Any) -> Contract:
        """Build the contract from its parsed JSON, refusing missing, unknown or ill-typed keys."""
        if not isinstance(tree, dict):
            raise _fail(f'{CONTRACT_KEY} is a JSON {type(tree).__name__}, not an object')
        missing = [k for k in _KEYS if k not in tree]
        unknown = sorted(str(k)[:40] for k in tree if k not in _KEYS)
        if missing or unknown:
            raise _fail(f'{CONTRACT_KEY} lacks {missing} / has unknown keys {unknown[:5]}')
        if tree['version'] != CONTRACT_VERSION or isinstance(tree['version'], bool):
            raise _fail(f"version is {str(tree['version'])[:20]!r}; this poem_ros reads"
                        f' version {CONTRACT_VERSION}')
        for key in ('joints', 'state_fields', 'state_layout', 'angles', 'actions', 'action_low',
                    'action_high'):
            if not isinstance(tree[key], list) or len(tree[key]) > MAX_ENTRIES:
                raise _fail(f'{key} must be a list of at most {MAX_ENTRIES} entries')
        return cls(
            joints=tuple(tree['joints']), state_fields=tuple(tree['state_fields']),
            state_layout=tuple(tree['state_layout']), angles=tuple(tree['angles']),
            actions=tuple(tree['actions']),
            action_low=_bounds(tree['action_low'], 'action_low', -math.inf),
            action_high=_bounds(tree['action_high'], 'action_high', math.inf),
            dt=tree['dt'], config_sha256=tree['config_sha256'], files=tree['files'],
            dtype=tree['dtype'],
        )


def _no_constant(name: str) -> None:
    """Refuse NaN and Infinity in the JSON (not JSON, and no field may hold them)."""
    raise ValueError(f'{name} is not a JSON number')


def contract_of(setup: ReadsBagSections, files: Mapping[str, str]) -> Contract:
    """
    Return the contract of an actor learned under ``setup``, exported from ``files``.

    ``files``: file name -> SHA-256 of the run's files (config.yaml, actor.state.pt, actor.pt2:
    those present); ``config_sha256`` is config.yaml's, '' where the run has none.
    """
    system, spec = make_system(setup), state_spec(setup)
    actions = command_joints(spec) or list(system.action_names)
    return Contract(
        joints=tuple(spec.joints),
        state_fields=tuple(spec.fields),
        state_layout=tuple(state_names(spec)),
        angles=tuple(int(i) for i in system.angles),
        actions=tuple(actions),
        action_low=tuple(float(x) for x in system.action_low),
        action_high=tuple(float(x) for x in system.action_high),
        dt=float(setup.system.dt),
        config_sha256=files.get('config.yaml', ''),
        files=dict(files),
    )
