"""Typed access to the fields of a loaded trial YAML: each reader names the dotted path of the field and
raises the matching :mod:`insertkit.board.exceptions` error (the primitives of the trial parser).
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping
from typing import Any

from insertkit.errors import QUOTE_LIMIT, quoted

from .exceptions import ConfigTypeError, MissingFieldError, OutOfRangeError, UnknownNameError
from .limits import _TOL


def _join(path: str, key: object) -> str:
    """The dotted path to `key`; a key that is not a short string is quoted, capped (a path names the
    user's keys, and a key can be a 400-digit number or a megabyte of text)."""
    name = key if isinstance(key, str) and len(key) <= QUOTE_LIMIT else quoted(key)
    return f"{path}.{name}" if path else name


def _finite(value: int | float) -> bool:
    try:
        return math.isfinite(value)
    except OverflowError:  # an integer beyond float's range (a 400-digit number)
        return False


class _FieldReader:
    """Reads typed fields; errors carry ``self.source`` (the file name)."""

    source: str

    def mapping(self, value: Any, path: str, what: str) -> dict[Any, Any]:
        if not isinstance(value, dict):
            raise ConfigTypeError(path, value, f"a mapping ({what})", source=self.source)
        return value

    def keys(self, node: Mapping[Any, Any], allowed: Iterable[str], path: str) -> None:
        allowed = tuple(allowed)
        for key in node:
            if key not in allowed:
                raise UnknownNameError(_join(path, key), key, allowed, source=self.source)

    def get(self, node: Mapping[Any, Any], key: str, path: str, expected: str) -> Any:
        if key not in node:
            raise MissingFieldError(_join(path, key), expected, source=self.source)
        return node[key]

    def number(self, node: Mapping[Any, Any], key: str, path: str, unit: str) -> float:
        value = self.get(node, key, path, f"a number in {unit}")
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not _finite(value):
            raise ConfigTypeError(_join(path, key), value, f"a finite number in {unit}", source=self.source)
        return float(value)

    def boolean(self, node: Mapping[Any, Any], key: str, path: str) -> bool:
        value = self.get(node, key, path, "True or False")
        if not isinstance(value, bool):
            raise ConfigTypeError(_join(path, key), value, "True or False", source=self.source)
        return value

    def string(self, node: Mapping[Any, Any], key: str, path: str) -> str:
        value = self.get(node, key, path, "a string")
        if not isinstance(value, str):
            raise ConfigTypeError(_join(path, key), value, "a string", source=self.source)
        return value

    def name(self, node: Mapping[Any, Any], key: str, path: str, allowed: Iterable[str]) -> str:
        allowed = tuple(allowed)
        value = self.get(node, key, path, "one of " + ", ".join(allowed))
        if value not in allowed:
            raise UnknownNameError(_join(path, key), value, allowed, source=self.source)
        return str(value)

    def in_range(self, value: float, path: str, low: float, high: float, unit: str, note: str = "") -> None:
        if not low - _TOL <= value <= high + _TOL:
            raise OutOfRangeError(path, value, low, high, unit, note=note, source=self.source)
