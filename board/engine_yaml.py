"""PyYAML set up for the engine's trial files (libyaml when available): a safe loader that refuses duplicate
mapping keys, and a safe dumper that writes booleans as ``True``/``False`` and never emits aliases.

`load_bounded` loads with a budget against alias bombs (`insertkit.bounded_yaml`).
"""

from __future__ import annotations

from typing import Any

import yaml

from insertkit import bounded_yaml
from insertkit.bounded_yaml import MAX_DEPTH, MAX_NODES

_SafeLoaderBase: Any = getattr(yaml, "CSafeLoader", yaml.SafeLoader)  # libyaml when available (faster)
_SafeDumperBase: Any = getattr(yaml, "CSafeDumper", yaml.SafeDumper)


class _Loader(_SafeLoaderBase):
    """Safe loader that refuses duplicate mapping keys (PyYAML silently keeps the last one)."""


def _construct_mapping(loader: _Loader, node: yaml.MappingNode, deep: bool = False) -> dict[Any, Any]:
    loader.flatten_mapping(node)
    seen: dict[Any, Any] = {}
    for key_node, _ in node.value:
        key = loader.construct_object(key_node, deep=deep)
        if key in seen:
            raise yaml.constructor.ConstructorError(
                "while constructing a mapping",
                node.start_mark,
                f"found duplicate key {key!r}",
                key_node.start_mark,
            )
        seen[key] = None
    return loader.construct_mapping(node, deep=deep)


_Loader.add_constructor(yaml.resolver.BaseResolver.DEFAULT_MAPPING_TAG, _construct_mapping)


def load_bounded(text: str, max_nodes: int = MAX_NODES, max_depth: int = MAX_DEPTH) -> Any:
    """`insertkit.bounded_yaml.load_bounded` with this module's loader (duplicate keys refused)."""
    return bounded_yaml.load_bounded(text, max_nodes, max_depth, loader_class=_Loader)


class _Dumper(_SafeDumperBase):
    """Writes booleans as ``True``/``False`` like the engine's file; never emits aliases."""

    def ignore_aliases(self, data: Any) -> bool:
        return True


_Dumper.add_representer(
    bool, lambda d, v: d.represent_scalar("tag:yaml.org,2002:bool", "True" if v else "False")
)
