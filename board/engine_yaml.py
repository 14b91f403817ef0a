"""PyYAML set up for the engine's trial files (libyaml when available): a safe loader that refuses duplicate
mapping keys, and a safe dumper that writes booleans as ``True``/``False`` and never emits aliases.

`load_bounded` loads with a budget: aliases share nodes, so a few hundred bytes (a "billion laughs" alias
bomb) expand to more nodes than memory holds wherever the document is walked or printed. The composed node
graph is measured first (each shared node once), and a document whose expansion passes `MAX_NODES` or
`MAX_DEPTH`, or that holds itself, is refused before anything walks it.
"""

from __future__ import annotations

from typing import Any

import yaml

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

# The engine's sample config expands to about 1,300 nodes, 9 deep; these leave a wide margin.
MAX_NODES = 200_000
MAX_DEPTH = 64


class DocumentTooLargeError(ValueError):
    """The document expands past the budget; `mark` is where (yaml's 0-based mark, or None)."""

    def __init__(self, problem: str, mark: Any) -> None:
        super().__init__(problem)
        self.problem, self.mark = problem, mark


def load_bounded(text: str, max_nodes: int = MAX_NODES, max_depth: int = MAX_DEPTH) -> Any:
    """`yaml.load(text, Loader=_Loader)` that raises DocumentTooLargeError for a document past the
    budget (module docstring), and yaml's own errors for malformed text."""
    loader = _Loader(text)
    try:
        node = loader.get_single_node()
        if node is None:
            return None
        _check_budget(node, max_nodes, max_depth)
        return loader.construct_document(node)
    finally:
        loader.dispose()


def _children(node: Any) -> list[Any]:
    if isinstance(node, yaml.MappingNode):
        return [n for pair in node.value for n in pair]
    if isinstance(node, yaml.SequenceNode):
        return list(node.value)
    return []


def _check_budget(root: Any, max_nodes: int, max_depth: int) -> None:
    """Count the nodes `root` expands to (a shared node counts each time it is used, but is visited
    once) without recursion; DocumentTooLargeError past the budget or on a node that contains itself."""
    size: dict[int, int] = {}
    path: list[int] = []  # the ids of the nodes above the one being visited
    stack: list[tuple[Any, bool]] = [(root, False)]
    while stack:
        node, leaving = stack.pop()
        if leaving:
            path.pop()
            size[id(node)] = min(max_nodes + 1, 1 + sum(size[id(c)] for c in _children(node)))
            if size[id(node)] > max_nodes:
                raise DocumentTooLargeError(
                    f"the document expands to more than {max_nodes} nodes (aliases of aliases: an alias "
                    "bomb?); a trial config needs a few thousand",
                    node.start_mark,
                )
            continue
        if id(node) in size:
            continue
        if id(node) in path:
            raise DocumentTooLargeError("an alias refers to a node that contains it", node.start_mark)
        if len(path) >= max_depth:
            raise DocumentTooLargeError(
                f"nested deeper than {max_depth} levels; a trial config needs about 10", node.start_mark
            )
        path.append(id(node))
        stack.append((node, True))
        stack.extend((c, False) for c in _children(node) if id(c) not in size)


class _Dumper(_SafeDumperBase):
    """Writes booleans as ``True``/``False`` like the engine's file; never emits aliases."""

    def ignore_aliases(self, data: Any) -> bool:
        return True


_Dumper.add_representer(
    bool, lambda d, v: d.represent_scalar("tag:yaml.org,2002:bool", "True" if v else "False")
)
