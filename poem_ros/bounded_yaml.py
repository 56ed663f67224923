"""
YAML from untrusted places (configs, sweep specs, a bag's metadata and stored config), bounded.

PyYAML's safe loader builds no objects, but it expands aliases as it constructs them and recurses
once per nesting level: a 600-byte "billion laughs" document takes minutes and gigabytes, and a
self-referencing anchor or 5000 nested brackets end in a RecursionError. :func:`load_yaml` refuses
aliases, nesting deeper than :data:`MAX_DEPTH`, documents larger than :data:`MAX_BYTES`, and a
key given twice in one mapping, each as one :class:`~poem_ros.errors.ConfigError` line naming the
source and the line.
"""

from __future__ import annotations

from typing import Any

from poem_ros.errors import ConfigError
import yaml

__all__ = ['MAX_BYTES', 'MAX_DEPTH', 'load_yaml', 'BoundedLoader']

MAX_BYTES = 4 << 20
"""No config, sweep spec or bag metadata of ours comes near 4 MiB."""

MAX_DEPTH = 32
"""Nesting levels (mappings and lists) a document may have; ours use five at most."""


class BoundedLoader(yaml.SafeLoader):
    """
    A safe loader that refuses aliases, deep nesting and duplicate keys.

    Events are checked as they are parsed, before any node is composed, so a hostile document
    costs no more than reading it once.
    """

    def compose_node(self, parent: Any, index: Any) -> Any:
        """Compose a node, refusing an alias or one level too many."""
        event = self.peek_event()
        if isinstance(event, yaml.AliasEvent):
            raise ConfigError(
                f'line {event.start_mark.line + 1}: YAML aliases (*{event.anchor}) are not'
                ' accepted here (a few bytes of anchors can expand to gigabytes); write the'
                ' values out'
            )
        self._depth = getattr(self, '_depth', 0) + 1
        try:
            if self._depth > MAX_DEPTH:
                raise ConfigError(
                    f'line {event.start_mark.line + 1}: nested more than {MAX_DEPTH} levels deep'
                )
            return super().compose_node(parent, index)
        finally:
            self._depth -= 1

    def construct_mapping(self, node: yaml.MappingNode, deep: bool = False) -> dict[Any, Any]:
        """Build the mapping, raising on a duplicate or unhashable key (YAML keeps the last)."""
        seen: set[Any] = set()
        for key_node, _ in node.value:
            key = self.construct_object(key_node, deep=deep)
            line = key_node.start_mark.line + 1
            try:
                duplicate = key in seen
            except TypeError:
                raise ConfigError(
                    f'line {line}: a key must be a plain value, not a {type(key).__name__}'
                ) from None
            if duplicate:
                raise ConfigError(
                    f"key '{key}' is given twice (line {line}); YAML would silently keep the last"
                )
            seen.add(key)
        return super().construct_mapping(node, deep=deep)


def load_yaml(data: str | bytes, source: str) -> Any:
    """
    Parse one YAML document from an untrusted place.

    ConfigError (one line naming ``source``) for anything that is not small, UTF-8, valid and
    free of aliases.
    """
    if len(data) > MAX_BYTES:
        raise ConfigError(f'{source}: {len(data)} bytes, more than the {MAX_BYTES} a YAML file'
                          ' here may have')
    if isinstance(data, bytes):
        try:
            data = data.decode('utf-8')
        except UnicodeDecodeError as exc:
            raise ConfigError(
                f'{source} is not UTF-8 text (byte {exc.start}: {data[exc.start:exc.start + 1]!r})'
            ) from None
    try:
        return yaml.load(data, Loader=BoundedLoader)
    except ConfigError as exc:
        raise ConfigError(f'{source}: {exc}') from None
    except yaml.YAMLError as exc:
        raise ConfigError(
            f'{source} is not valid YAML: {" ".join(str(exc).split())[:300]}'
        ) from None
    except RecursionError:
        raise ConfigError(f'{source}: nested too deeply to read') from None
