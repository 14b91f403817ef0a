"""YAML read within a budget: aliases share nodes, so a few hundred bytes (a "billion laughs" alias bomb)
expand to more nodes than memory holds wherever the document is walked or printed. `load_bounded` composes
the node graph first, measures what it expands to (each shared node once), and refuses a document past
`MAX_NODES` or `MAX_DEPTH`, or one that holds itself, before anything walks it. Every file insertkit reads
from a user (trial configs, capture sets, calibrations) goes through it.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import yaml

from insertkit.errors import one_line

_SafeLoader: Any = getattr(yaml, "CSafeLoader", yaml.SafeLoader)  # libyaml when available (faster)

# The engine's sample config expands to about 1,300 nodes, 9 deep; these leave a wide margin.
MAX_NODES = 200_000
MAX_DEPTH = 64


class DocumentTooLargeError(ValueError):
    """The document expands past the budget; `mark` is where (yaml's 0-based mark, or None)."""

    def __init__(self, problem: str, mark: Any) -> None:
        super().__init__(problem)
        self.problem, self.mark = problem, mark


def load_bounded(
    text: str, max_nodes: int = MAX_NODES, max_depth: int = MAX_DEPTH, loader_class: Any = None
) -> Any:
    """`yaml.load(text, Loader=loader_class)` (a safe loader by default) that raises
    DocumentTooLargeError for a document past the budget (module docstring), and yaml's own errors for
    malformed text."""
    loader = (loader_class or _SafeLoader)(text)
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
                    "bomb?); a trial config needs a few thousand, a calibration a few hundred",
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


def load_file(path: Path, error: type[Exception]) -> Any:
    """The YAML document in a user's file, or `error` with one line saying why: not UTF-8 text, not YAML,
    nested too deep, or past the budget."""
    try:
        text = path.read_bytes().decode("utf-8")
    except UnicodeDecodeError as exc:
        raise error(f"{path}: not UTF-8 text (byte {exc.start} of the file); is it the right file?") from None
    try:
        return load_bounded(text)
    except DocumentTooLargeError as exc:
        raise error(f"{path}: {exc.problem}") from None
    except yaml.YAMLError as exc:
        raise error(f"{path}: not valid YAML ({one_line(exc, 240)})") from None
    except RecursionError:  # deep nesting can exhaust the composer before the budget is checked
        raise error(f"{path}: nested deeper than {MAX_DEPTH} levels") from None
