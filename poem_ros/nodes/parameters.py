"""
The config keys a node reads, as declared ROS parameters with their descriptions, types and ranges.

A node resolves its parameter overrides (``--params-file``, ``-p``) into one full, checked Setup (a
file holding other nodes' keys loads too), then declares the keys of the sections it reads with
those values, so ``ros2 param list/describe/get`` show what that node uses and nothing else, as
generate_parameter_library scopes a node's parameters. Keys are read once at start unless the node
names them live: a ``ros2 param set`` of any other key is refused with the reason, and a live key
is checked as a config file is (type, range) and handed to the node, which applies it or refuses
it.
"""

from __future__ import annotations

from collections.abc import Callable, Collection
import typing
from typing import Any, TYPE_CHECKING

from poem_ros.errors import PoemError
from poem_ros.schema import flatten, key_descriptions, key_types, unflatten
from poem_ros.settings import Setup, setup_from_tree
from rcl_interfaces.msg import ParameterDescriptor, ParameterType, SetParametersResult
from rclpy.parameter import Parameter

if TYPE_CHECKING:
    from rclpy.node import Node

__all__ = ['ROS_OWN', 'resolve_overrides', 'in_scope', 'declare_settings', 'descriptor_of']

ROS_OWN = frozenset({'use_sim_time', 'start_type_description_service'})
"""Parameters rclpy declares itself; never config keys."""

_ARRAYS = {float: ParameterType.PARAMETER_DOUBLE_ARRAY, int: ParameterType.PARAMETER_INTEGER_ARRAY,
           str: ParameterType.PARAMETER_STRING_ARRAY, bool: ParameterType.PARAMETER_BOOL_ARRAY}
_SCALARS = {float: ParameterType.PARAMETER_DOUBLE, int: ParameterType.PARAMETER_INTEGER,
            str: ParameterType.PARAMETER_STRING, bool: ParameterType.PARAMETER_BOOL}
_UNSET = {
    float: Parameter.Type.DOUBLE_ARRAY,
    int: Parameter.Type.INTEGER_ARRAY,
    str: Parameter.Type.STRING_ARRAY,
    bool: Parameter.Type.BOOL_ARRAY,
}


def _ours(name: str) -> bool:
    """Whether a parameter name is a config key rather than ROS's own (or a QoS override)."""
    return name not in ROS_OWN and not name.startswith('qos_overrides.')


def resolve_overrides(node: Node) -> Setup:
    """
    Return the node's parameter overrides as one full, checked Setup.

    A misspelt key is a ConfigError naming the valid ones.
    """
    overrides = node._parameter_overrides  # rclpy's parsed --params-file / -p values
    types = key_types(Setup)
    return setup_from_tree(unflatten({n: _carried(p.value, types.get(n))
                                      for n, p in overrides.items() if _ours(n)}))


def _carried(value: Any, tp: Any) -> Any:
    """
    Return a parameter's value as a config file means it.

    rcl's YAML parser cannot type an empty list (``angle_joints: []``) and hands it over unset
    (None): for a list-typed key that is the empty list the file wrote, as the poem CLI reads it.
    """
    if value is None and typing.get_origin(tp) is tuple:
        return []
    return value


def in_scope(key: str, sections: Collection[str]) -> bool:
    """
    Whether a dotted key belongs to a node's sections.

    Each entry names a section (``teleop``), a top-level key (``gamma``) or one key
    (``learner.out_dir``).
    """
    return any(key == s or key.startswith(f'{s}.') for s in sections)


def descriptor_of(key: str, tp: Any, live: bool) -> ParameterDescriptor:
    """
    Return the descriptor of one key.

    Its one-line description, type, range or choices, and whether it is live.
    """
    help_, rng = key_descriptions(Setup)[key]
    origin = typing.get_origin(tp)
    constraints = [rng] if rng else []
    constraints.append('live: applied while the node runs' if live else 'read once at start')
    if origin is tuple:
        kind = _ARRAYS[typing.get_args(tp)[0]]
    elif tp in _SCALARS:
        kind = _SCALARS[tp]
    else:  # float | str ('auto' or a number)
        kind = ParameterType.PARAMETER_NOT_SET
    return ParameterDescriptor(
        name=key,
        type=kind,
        description=help_,
        additional_constraints='; '.join(constraints),
        dynamic_typing=kind == ParameterType.PARAMETER_NOT_SET,
    )


def declare_settings(node: Node, setup: Setup, sections: Collection[str],
                     live: frozenset[str] = frozenset(),
                     apply: Callable[[Setup], None] | None = None) -> None:
    """
    Declare the keys of ``sections`` (see :func:`in_scope`) with ``setup``'s values; guard sets.

    The node's own keys only: the others stay in ``setup`` at the values the overrides gave them.
    Keys outside ``live`` are refused with the reason; a live change is checked into a new Setup
    and passed to ``apply`` (which raises a PoemError to refuse).
    """
    types = key_types(Setup)
    for key, value in flatten(setup.to_tree()).items():
        if not in_scope(key, sections):
            continue
        descriptor = descriptor_of(key, types[key], key in live)
        if isinstance(value, list) and not value:
            node.declare_parameter(
                key, _UNSET[typing.get_args(types[key])[0]], descriptor, ignore_override=True
            )
        else:
            node.declare_parameter(key, value, descriptor, ignore_override=True)
    current = {'setup': setup}

    def on_set(params: list[Parameter]) -> SetParametersResult:
        ours = [p for p in params if _ours(p.name)]
        if not ours:
            return SetParametersResult(successful=True)
        frozen = [p.name for p in ours if p.name not in live]
        if frozen:
            return SetParametersResult(
                successful=False,
                reason=(
                    f'{frozen[0]} is read once at start (it shapes topics, models or files):'
                    ' restart the node with the new value; live on this node:'
                    f" {', '.join(sorted(live)) or 'none'}"
                ),
            )
        try:
            new = current['setup'].override(unflatten({p.name: p.value for p in ours}))
            if apply is not None:
                apply(new)
        except PoemError as exc:
            return SetParametersResult(successful=False, reason=str(exc).splitlines()[0])
        current['setup'] = new
        return SetParametersResult(successful=True)

    node.add_on_set_parameters_callback(on_set)
