"""Episode policies by name: the built-ins, and any registered by an installed package under the
entry-point group `insertkit.episode_policies` (a zero-argument factory returning an EpisodePolicy)."""

from __future__ import annotations

from collections.abc import Callable
from importlib.metadata import entry_points

from insertkit.lastmile.teacher import PrivilegedTeacher

ENTRY_POINT_GROUP = "insertkit.episode_policies"
BUILTIN: dict[str, Callable] = {"teacher": PrivilegedTeacher}


class UnknownPolicyError(KeyError):
    def __str__(self) -> str:
        return str(self.args[0])


def available() -> dict[str, Callable]:
    found = dict(BUILTIN)
    for ep in entry_points(group=ENTRY_POINT_GROUP):
        found.setdefault(ep.name, ep.load)
    return found


def factory(name: str) -> Callable:
    policies = available()
    if name not in policies:
        raise UnknownPolicyError(
            f"policy {name!r} is not installed; available: {', '.join(sorted(policies))}"
        )
    entry = policies[name]
    return entry if name in BUILTIN else entry()
