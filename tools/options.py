"""KEY=VALUE command-line options for a plugin's constructor (`--lastmile-option`, `--prior-option`)."""

from __future__ import annotations

import json
from collections.abc import Iterable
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
