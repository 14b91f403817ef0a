"""Named plugins: built-ins plus what installed packages declare under an entry-point group.

The one registry mechanism behind every swappable part chosen by name (last-mile policies in
``insertkit.lastmile.registry``, port and plug-pose estimators in ``insertkit.episodes.estimators``). A
package adds one by declaring, in its own pyproject.toml,

    [project.entry-points."<group>"]
    my_part = "my_package.module:MyPart"

Built-ins are known directly too (a source checkout whose package metadata predates them still has
them), and a built-in wins over a same-named entry point.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable, Mapping
from dataclasses import dataclass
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


def available(
    kind: str, group: str, builtin: Mapping[str, str | Callable[..., Any]]
) -> dict[str, PluginSpec]:
    """Every name -> where it comes from: the built-ins, then the group's entry points."""
    found = {name: PluginSpec(kind, name, value, "builtin") for name, value in builtin.items()}
    for ep in entry_points(group=group):
        found.setdefault(ep.name, PluginSpec(kind, ep.name, ep.value, _dist_name(ep)))
    return found


def find(
    specs: Mapping[str, PluginSpec], name: str, kind: str, unknown: type[Exception] = UnknownPluginError
) -> PluginSpec:
    """The spec named ``name``, or ``unknown`` naming what is available."""
    if name not in specs:
        raise unknown(f"{kind} {name!r} is not known; available: {', '.join(sorted(specs))}")
    return specs[name]
