"""Named packaged data: resolve a command-line value that is either a packaged name or a path.

The validation-set definitions and the trial configs ship in the wheel as package data of
``insertkit.datasets``; ``datasets/index.json`` names them. A name therefore works from any directory
(``--set standoff_2cm``, ``--config aic_sample``), while a path that exists always wins, so a user's own
files keep working. Standard library only: the CLI resolves names before it imports anything heavy.
"""

from __future__ import annotations

import functools
import json
import os
from dataclasses import dataclass
from importlib import resources
from pathlib import Path

from insertkit.errors import UsageError

PACKAGE = "insertkit.datasets"
INDEX = "index.json"
FORMAT = "insertkit-datasets/1"
# kind -> what a path of that kind is (for the error message when neither a path nor a name matches)
KINDS = {
    "validation-set": "a folder holding set.yaml",
    "trial-config": "an AIC trial YAML file",
}


@dataclass(frozen=True)
class Resource:
    """One packaged data item: its name, kind, a one-line description and where it lies on disk."""

    name: str
    kind: str
    description: str
    path: Path

    def to_json(self) -> dict[str, str]:
        return {"name": self.name, "kind": self.kind, "description": self.description, "path": str(self.path)}


def package_root() -> Path:
    """The installed ``insertkit.datasets`` folder (the checkout's ``datasets/`` in an editable install)."""
    root = resources.files(PACKAGE)
    # pip installs a wheel unpacked, so this is a folder; the loaders need real paths, which a zipped
    # install (not something pip makes) could not give without extracting.
    if not isinstance(root, Path):
        raise RuntimeError(f"{PACKAGE} is not installed as a folder ({root!r}); reinstall insertkit with pip")
    return root


@functools.cache
def packaged() -> tuple[Resource, ...]:
    """Everything ``datasets/index.json`` lists, in its order; a broken index is a packaging bug."""
    root = package_root()
    index = root / INDEX
    try:
        doc = json.loads(index.read_text(encoding="utf-8"))
    except (OSError, ValueError) as exc:
        raise RuntimeError(
            f"{index}: cannot read the packaged data index ({exc}); reinstall insertkit"
        ) from None
    if not isinstance(doc, dict) or doc.get("format") != FORMAT:
        raise RuntimeError(
            f"{index}: format {doc.get('format') if isinstance(doc, dict) else None!r}, not {FORMAT!r}"
        )
    out = []
    for entry in doc.get("resources", []):
        if entry.get("kind") not in KINDS:
            raise RuntimeError(
                f"{index}: {entry.get('name')!r} has kind {entry.get('kind')!r}; known: {list(KINDS)}"
            )
        out.append(Resource(entry["name"], entry["kind"], entry["description"], root / entry["path"]))
    return tuple(out)


def names(kind: str) -> list[str]:
    """The packaged names of one kind."""
    _check_kind(kind)
    return [r.name for r in packaged() if r.kind == kind]


def find(name: str, kind: str) -> Resource | None:
    """The packaged resource of this kind and name, or None."""
    _check_kind(kind)
    return next((r for r in packaged() if r.kind == kind and r.name == name), None)


def resolve(value: str | os.PathLike[str], kind: str, option: str) -> Path:
    """``value`` as a path when it exists, else the packaged resource of that name.

    ``option`` names the command-line option in the error: an unknown name raises the project's
    UsageError (one line, exit 2 at the CLI) listing what is packaged and saying that a path works too.
    """
    _check_kind(kind)
    path = Path(value)
    if path.exists():
        return path
    hit = find(os.fspath(value), kind)
    if hit is not None:
        return hit.path
    known = ", ".join(names(kind)) or "none"
    raise UsageError(
        f"{option} {os.fspath(value)}: no such path and no packaged {kind} of that name "
        f"(packaged: {known}; see `insertkit datasets`); a path to {KINDS[kind]} also works"
    )


def resolve_set(value: str | os.PathLike[str], option: str = "--set") -> Path:
    """A validation set: a packaged name (``standoff_2cm``) or a folder holding set.yaml (or the file)."""
    return resolve(value, "validation-set", option)


def resolve_config(value: str | os.PathLike[str], option: str = "--config") -> Path:
    """A trial config: a packaged name (``aic_sample``) or an AIC trial YAML path."""
    return resolve(value, "trial-config", option)


def _check_kind(kind: str) -> None:
    if kind not in KINDS:  # a programming error, not bad input
        raise ValueError(f"kind {kind!r} is not known; use one of {list(KINDS)}")


__all__ = [
    "KINDS",
    "Resource",
    "find",
    "names",
    "package_root",
    "packaged",
    "resolve",
    "resolve_config",
    "resolve_set",
]
