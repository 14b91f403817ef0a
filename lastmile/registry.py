"""Last-mile policies by name: the entry-point group `insertkit.lastmile`.

A package adds a policy by declaring, in its own pyproject.toml,

    [project.entry-points."insertkit.lastmile"]
    my_policy = "my_package.module:MyPolicy"

where `MyPolicy` is a class (or any zero-or-keyword-argument factory) whose instances satisfy
`insertkit.api.LastMilePolicy` (the policy API, the one module of insertkit a plugin needs to import).
Nothing in insertkit changes. insertkit's own built-ins are declared the same way in its pyproject.toml
and are also known here directly, so they work from a source checkout whose package metadata predates
them (the mechanism, shared with the estimators, is `insertkit.plugins`).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from insertkit import plugins
from insertkit.api import LastMilePolicy

ENTRY_POINT_GROUP = "insertkit.lastmile"
KIND = "last-mile policy"
BUILTIN = {
    "geometric": "insertkit.lastmile.geometric:GeometricDescent",
    "search": "insertkit.lastmile.search:SpiralSearch",
    "fallback": "insertkit.lastmile.fallback:Fallback",
    "residual_sac": "insertkit.lastmile.learned:ResidualSACPolicy",
    "rlpd": "insertkit.lastmile.learned:RLPDPolicy",
    "gt_pose": "insertkit.lastmile.learned:GTPosePolicy",
    "bc_probe": "insertkit.lastmile.learned:BCProbePolicy",
}
PolicySpec = plugins.PluginSpec


class UnknownLastMilePolicyError(plugins.UnknownPluginError):
    pass


class BrokenLastMilePolicyError(plugins.BrokenPluginError):
    """An installed entry point that cannot be imported or does not make a last-mile policy."""


def available() -> dict[str, PolicySpec]:
    """Every last-mile policy name -> where it comes from. Built-ins win over a same-named entry point."""
    return plugins.available(KIND, ENTRY_POINT_GROUP, BUILTIN)


def load(name: str) -> Callable[..., Any]:
    """The class (or factory) registered under `name`."""
    return plugins.find(available(), name, KIND, UnknownLastMilePolicyError).load(BrokenLastMilePolicyError)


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
