"""Last-mile policies by name: the entry-point group `insertkit.lastmile`.

A package adds a policy by declaring, in its own pyproject.toml,

    [project.entry-points."insertkit.lastmile"]
    my_policy = "my_package.module:MyPolicy"

where `MyPolicy` is a class (or any zero-or-keyword-argument factory) whose instances satisfy
`insertkit.api.LastMilePolicy` (the policy API, the one module of insertkit a plugin needs to import).
Nothing in insertkit changes. insertkit's own built-ins are declared the same way in its pyproject.toml
and are also known here directly, so they work from a source checkout whose package metadata predates
them.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable
from dataclasses import dataclass
from importlib.metadata import EntryPoint, entry_points
from typing import Any

from insertkit.api import LastMilePolicy
from insertkit.errors import InsertkitError

ENTRY_POINT_GROUP = "insertkit.lastmile"
BUILTIN = {
    "geometric": "insertkit.lastmile.geometric:GeometricDescent",
    "search": "insertkit.lastmile.search:SpiralSearch",
    "residual_sac": "insertkit.lastmile.learned:ResidualSACPolicy",
    "rlpd": "insertkit.lastmile.learned:RLPDPolicy",
    "gt_pose": "insertkit.lastmile.learned:GTPosePolicy",
    "bc_probe": "insertkit.lastmile.learned:BCProbePolicy",
}


class UnknownLastMilePolicyError(InsertkitError, KeyError):
    def __str__(self) -> str:
        return str(self.args[0])


class BrokenLastMilePolicyError(InsertkitError, ImportError):
    """An installed entry point that cannot be imported or does not make a last-mile policy."""


@dataclass(frozen=True)
class PolicySpec:
    name: str
    value: str  # "module:attr"
    source: str  # "builtin" or the distribution that declares it

    def load(self) -> Callable[..., Any]:
        module, _, attr = self.value.partition(":")
        try:
            obj: Any = importlib.import_module(module)
            for part in attr.split(".") if attr else ():
                obj = getattr(obj, part)
        except Exception as e:
            raise BrokenLastMilePolicyError(
                f"last-mile policy {self.name!r} ({self.value}, from {self.source}) cannot be loaded: "
                f"{type(e).__name__}: {e}"
            ) from e
        if not callable(obj):
            raise BrokenLastMilePolicyError(
                f"last-mile policy {self.name!r} ({self.value}, from {self.source}) is not a class or factory"
            )
        return obj


def _dist_name(ep: EntryPoint) -> str:
    dist = getattr(ep, "dist", None)
    return dist.name if dist is not None else "an installed package"


def available() -> dict[str, PolicySpec]:
    """Every last-mile policy name -> where it comes from. Built-ins win over a same-named entry point."""
    found = {name: PolicySpec(name, value, "builtin") for name, value in BUILTIN.items()}
    for ep in entry_points(group=ENTRY_POINT_GROUP):
        found.setdefault(ep.name, PolicySpec(ep.name, ep.value, _dist_name(ep)))
    return found


def load(name: str) -> Callable[..., Any]:
    """The class (or factory) registered under `name`."""
    policies = available()
    if name not in policies:
        raise UnknownLastMilePolicyError(
            f"last-mile policy {name!r} is not installed; available: {', '.join(sorted(policies))}"
        )
    return policies[name].load()


def create(name: str, **kwargs: Any) -> Any:
    """An instance of the policy registered under `name`, checked against the interface."""
    policy = load(name)(**kwargs)
    if not isinstance(policy, LastMilePolicy):
        missing = [a for a in ("name", "reset", "act") if not hasattr(policy, a)]
        raise BrokenLastMilePolicyError(
            f"last-mile policy {name!r} made a {type(policy).__name__} without {missing}; "
            "a policy needs `name`, `reset(task, handoff)` and `act(obs)`"
        )
    return policy
