"""Named plugins: built-ins plus what installed packages declare under an entry-point group.

The one registry mechanism behind every swappable part chosen by name (last-mile policies in
``insertkit.lastmile.registry``, port estimators in ``insertkit.tracker.estimators``, plug-pose estimators
in ``insertkit.episodes.estimators``). A package adds one by declaring, in its own pyproject.toml,

    [project.entry-points."<group>"]
    my_part = "my_package.module:MyPart"

Built-ins are known directly too (a source checkout whose package metadata predates them still has
them), and a built-in wins over a same-named entry point.

A group's entry points are scanned once per import path (`declared`): scanning every installed
distribution's metadata costs tens of ms, and the staged pipeline and the CLI look names up per trial.
The scan is memoized (`functools.lru_cache`) rather than held in a registry object because it is a pure
function of the group and the import path, whose answer never depends on what was looked up before; an
object built once would have to be passed through the CLI, the factories and the spawned workers, or be a
module global. A distribution put on `sys.path` later is a new path, so it is found; one installed into a
folder already on the path while the process runs is not, until the next process.
"""

from __future__ import annotations

import importlib
import sys
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from functools import lru_cache
from importlib.metadata import EntryPoint, entry_points
from typing import Any

from insertkit.errors import InsertkitError


class UnknownPluginError(InsertkitError, KeyError):
    def __str__(self) -> str:
        return str(self.args[0])


class BrokenPluginError(InsertkitError, ImportError):
    """An installed entry point that cannot be imported or is not a class or factory."""


@dataclass(frozen=True)
class PluginSpec:
    kind: str  # what it is, for messages: "last-mile policy", "port estimator"
    name: str
    value: str | Callable[..., Any]  # "module:attr", or the class itself for an in-process built-in
    source: str  # "builtin" or the distribution that declares it

    def load(self, broken: type[Exception] = BrokenPluginError) -> Callable[..., Any]:
        """The class (or factory); ``broken`` is the error raised when it cannot be loaded."""
        if callable(self.value):
            return self.value
        module, _, attr = self.value.partition(":")
        try:
            obj: Any = importlib.import_module(module)
            for part in attr.split(".") if attr else ():
                obj = getattr(obj, part)
        except Exception as e:
            raise broken(
                f"{self.kind} {self.name!r} ({self.value}, from {self.source}) cannot be loaded: "
                f"{type(e).__name__}: {e}"
            ) from e
        if not callable(obj):
            raise broken(
                f"{self.kind} {self.name!r} ({self.value}, from {self.source}) is not a class or factory"
            )
        return obj


def _dist_name(ep: EntryPoint) -> str:
    dist = getattr(ep, "dist", None)
    return dist.name if dist is not None else "an installed package"


@lru_cache(maxsize=64)
def declared(group: str, path: tuple[str, ...]) -> tuple[tuple[str, str, str], ...]:
    """(name, "module:attr", distribution) of each entry point in `group` found on the import path `path`
    (importlib.metadata scans `sys.path` itself: `path` is its value, and the cache key). Immutable, so no
    caller can change what the next one gets."""
    return tuple((ep.name, ep.value, _dist_name(ep)) for ep in entry_points(group=group))


def available(
    kind: str, group: str, builtin: Mapping[str, str | Callable[..., Any]]
) -> dict[str, PluginSpec]:
    """Every name -> where it comes from: the built-ins, then the group's entry points (scanned once per
    import path, `declared`)."""
    found = {name: PluginSpec(kind, name, value, "builtin") for name, value in builtin.items()}
    for name, value, source in declared(group, tuple(sys.path)):
        found.setdefault(name, PluginSpec(kind, name, value, source))
    return found


def find(
    specs: Mapping[str, PluginSpec], name: str, kind: str, unknown: type[Exception] = UnknownPluginError
) -> PluginSpec:
    """The spec named ``name``, or ``unknown`` naming what is available."""
    if name not in specs:
        raise unknown(f"{kind} {name!r} is not known; available: {', '.join(sorted(specs))}")
    return specs[name]
