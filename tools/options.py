"""KEY=VALUE command-line options for a plugin's constructor (`--lastmile-option`, `--prior-option`)."""

from __future__ import annotations

import json
from collections.abc import Iterable
from pathlib import Path
from typing import Any

from insertkit.errors import UsageError


def parse_key_values(items: Iterable[str], flag: str) -> dict[str, Any]:
    """{"follow_gain": 0.0, ...} from ["follow_gain=0", ...]. A value is read as JSON (numbers, true,
    false, lists) and kept as a string otherwise."""
    out: dict[str, Any] = {}
    for item in items:
        key, sep, raw = item.partition("=")
        if not sep or not key.strip().isidentifier():
            raise UsageError(f"{flag} {item!r}: write KEY=VALUE, e.g. {flag} follow_gain=0")
        try:
            out[key.strip()] = json.loads(raw)
        except json.JSONDecodeError:
            out[key.strip()] = raw
    return out


def parse_floats(value: str, flag: str, n: int) -> tuple[float, ...]:
    """(0.0003, 0.005) from "0.0003,0.005"; UsageError (one line) when it is not `n` numbers."""
    parts = [v.strip() for v in value.split(",")]
    try:
        out = tuple(float(v) for v in parts)
    except ValueError:
        out = ()
    if len(out) != n:
        example = ",".join(["0.001"] * n)
        raise UsageError(f"{flag} {value!r}: write {n} comma-separated numbers, e.g. {flag} {example}")
    return out


def check_option_types(made: Any, options: dict[str, Any], flag: str) -> None:
    """UsageError (one line) when a value's kind differs from its default's: `follow_gain=abc` for a float
    would construct, then fail in every trial. The default is the constructor's keyword, else the field of
    the policy's `config` dataclass (the built-ins take `**overrides` of it); an option without a bool,
    number or string default is not checked."""
    import dataclasses
    import inspect

    params = inspect.signature(type(made)).parameters
    config = getattr(made, "config", None)
    fields = {f.name: f for f in dataclasses.fields(config)} if dataclasses.is_dataclass(config) else {}
    for key, value in options.items():
        if key in params and params[key].default is not inspect.Parameter.empty:
            default = params[key].default
        elif key in fields and fields[key].default is not dataclasses.MISSING:
            default = fields[key].default
        else:
            continue
        want = _kind(default)
        if want is not None and _kind(value) != want:
            raise UsageError(f"{flag} {key}={value!r}: expected a {want} (the default is {default!r})")


def _kind(value: Any) -> str | None:
    if isinstance(value, bool):
        return "bool"
    if isinstance(value, int | float):
        return "number"
    if isinstance(value, str):
        return "string"
    return None


def check_writable(path: Path, flag: str, folder: bool = False) -> None:
    """UsageError (one line) unless `path` (a file, or with `folder` a folder) can be written, checked
    before any work and without writing anything: it is not the wrong kind of thing, and the nearest
    existing folder above it is a folder this process may write in."""
    import os

    if path.exists() and path.is_dir() != folder:
        kind = "a folder" if path.is_dir() else "a file"
        raise UsageError(f"{flag} {path}: is {kind}; pass {'a folder' if folder else 'a file'} path")
    parent = path.parent
    while not parent.exists() and parent != parent.parent:
        parent = parent.parent
    if not parent.is_dir():
        raise UsageError(f"{flag} {path}: {parent} is not a folder; pass a path under a folder")
    if not os.access(parent, os.W_OK | os.X_OK):
        raise UsageError(f"{flag} {path}: {parent} is not writable; pass a path you may write")
