"""Episode policies by name.

Two kinds of name work with `insertkit episode --policy NAME`:

- an **episode policy** drives the whole trial (`insert(cell) -> bool`): the built-in `teacher`, and any
  zero-argument factory an installed package registers under the entry-point group
  `insertkit.episode_policies`;
- a **last-mile policy** (entry-point group `insertkit.lastmile`, see `insertkit.lastmile.registry`):
  the name means "the staged pipeline (estimate, plan, approach, handoff) finished by that policy".

An episode-policy name wins over a last-mile policy of the same name.
"""

from __future__ import annotations

from collections.abc import Callable
from importlib.metadata import entry_points
from typing import Any

from insertkit.errors import InsertkitError
from insertkit.geometry_ctrl.teacher import PrivilegedTeacher

ENTRY_POINT_GROUP = "insertkit.episode_policies"
BUILTIN: dict[str, Callable] = {"teacher": PrivilegedTeacher}


class UnknownPolicyError(InsertkitError, KeyError):
    def __str__(self) -> str:
        return str(self.args[0])


def episode_policies() -> dict[str, Callable]:
    found = dict(BUILTIN)
    for ep in entry_points(group=ENTRY_POINT_GROUP):
        found.setdefault(ep.name, ep.load)
    return found


def lastmile_policies() -> list[str]:
    from insertkit.lastmile import registry

    return sorted(registry.available())


def _staged_loader(name: str) -> Callable:
    def load() -> Callable:
        from insertkit.episodes.staged import staged_factory

        return staged_factory(name)

    return load


def available() -> dict[str, Callable]:
    """Every runnable name -> a loader of its factory (episode policies, then staged last-mile ones)."""
    found = episode_policies()
    for name in lastmile_policies():
        found.setdefault(name, _staged_loader(name))
    return found


def kind(name: str) -> str:
    """'episode' or 'lastmile' for a known name; raises UnknownPolicyError otherwise."""
    if name in episode_policies():
        return "episode"
    if name in lastmile_policies():
        return "lastmile"
    raise UnknownPolicyError(
        f"policy {name!r} is not installed; available: {', '.join(sorted(episode_policies()))} "
        f"(episode policies); {', '.join(lastmile_policies())} (last-mile policies, run in the staged "
        "pipeline)"
    )


def factory(name: str, **staged: Any) -> Callable:
    """A zero-argument factory for `name`. For a last-mile policy, `staged` holds `StagedConfig` fields
    (estimator, plug_pose, handoff, ...); for an episode policy it must be empty."""
    if kind(name) == "lastmile":
        from insertkit.episodes.staged import staged_factory

        return staged_factory(name, **staged)
    if staged:
        raise UnknownPolicyError(
            f"policy {name!r} is an episode policy; staged-pipeline options {sorted(staged)} do not apply"
        )
    policies = episode_policies()
    entry = policies[name]
    return entry if name in BUILTIN else entry()
