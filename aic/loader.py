"""Load a participant's policy class the way `aic_model` does: import the module named by the `policy`
parameter (a dotted name on the Python path) and take its class of the same name as the last part."""

from __future__ import annotations

import importlib
import inspect
import sys
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from typing import Any

from insertkit.errors import UsageError


class PolicyLoadError(UsageError):
    """The policy module cannot be imported, or has no class of its name."""


@contextmanager
def on_path(folders: Sequence[str]) -> Iterator[None]:
    """`folders` at the front of sys.path inside the block (a policy package outside the environment)."""
    added = [str(f) for f in folders if str(f) not in sys.path]
    sys.path[:0] = added
    try:
        yield
    finally:
        for f in added:
            if f in sys.path:
                sys.path.remove(f)


def load_policy_class(name: str) -> type:
    """The class `name.split('.')[-1]` of the module `name`; call inside `standins.visible()`. The module
    (and its parents that this import added) is dropped from sys.modules afterwards by `forget`."""
    from insertkit.aic.standins import UnsupportedStandinError

    try:
        module = importlib.import_module(name)
    except UnsupportedStandinError as exc:
        raise PolicyLoadError(str(exc)) from None
    except ModuleNotFoundError as exc:
        if exc.name and (name == exc.name or name.startswith(exc.name + ".")):
            raise PolicyLoadError(
                f"policy {name!r}: no module {exc.name!r} on the Python path; pass its folder with "
                "--path DIR (the folder that holds the package)"
            ) from None
        raise PolicyLoadError(
            f"policy {name!r} imports {exc.name!r}, which is not installed and is not one of the AIC "
            "bridge's stand-ins (see `insertkit aic run --help`)"
        ) from None
    expected = name.split(".")[-1]
    cls: Any = dict(inspect.getmembers(module, inspect.isclass)).get(expected)
    if cls is None:
        raise PolicyLoadError(f"policy {name!r}: class {expected} not in module {name}")
    return cls


def forget(name: str, before: set[str]) -> None:
    """Drop the policy's modules imported since `before` (its package, or just the module when it is
    insertkit's own), so the next run imports them again against its own stand-ins."""
    top = name.split(".")[0]
    prefix = name if top == "insertkit" else top
    for mod_name in [n for n in sys.modules if n not in before]:
        if mod_name == prefix or mod_name.startswith(prefix + "."):
            del sys.modules[mod_name]
