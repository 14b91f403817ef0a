"""Errors raised while reading, validating or writing an AIC trial configuration.

Every error is an :class:`InsertkitConfigError` (a :class:`ValueError`), so ``except ValueError`` still works.
Each subclass is one way to be wrong. Messages always carry the dotted field path
(``trials.trial_2.scene.task_board.nic_rail_1.entity_pose.translation``), the offending value and what
would have been accepted; the same pieces are kept as attributes (``path``, ``value``, ``source``) so
callers and tests need not parse the text.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

from insertkit.errors import InsertkitError, quoted

__all__ = [
    "ConfigSyntaxError",
    "ConfigTypeError",
    "InconsistentTaskError",
    "InsertkitConfigError",
    "MissingFieldError",
    "OutOfRangeError",
    "UnknownNameError",
]


def _rebuild(cls: type[InsertkitConfigError], args: tuple[Any, ...], kwargs: dict[str, Any]) -> Any:
    return cls(*args, **kwargs)


class InsertkitConfigError(InsertkitError, ValueError):
    """Base class: a trial configuration that the engine would reject or misinterpret."""

    def __init__(self, detail: str, *, path: str | None = None, source: str | None = None) -> None:
        self.detail = detail
        self.path = path
        self.source = source
        where = ": ".join(p for p in (source, path) if p)
        super().__init__(f"{where}: {detail}" if where else detail)
        self._init_args: tuple[tuple[Any, ...], dict[str, Any]] = (
            (detail,),
            {"path": path, "source": source},
        )

    # Subclasses take different constructor arguments; keep them picklable (multiprocessing, pytest-xdist).
    def __reduce__(self) -> tuple[Any, ...]:
        args, kwargs = self._init_args
        return (_rebuild, (type(self), args, kwargs))


class ConfigSyntaxError(InsertkitConfigError):
    """The text is not valid YAML (or repeats a key). ``line``/``column`` are 1-based, from yaml's mark."""

    def __init__(
        self, problem: str, *, line: int | None, column: int | None, source: str | None = None
    ) -> None:
        self.line = line
        self.column = column
        at = f"line {line}, column {column}: " if line is not None else ""
        super().__init__(f"{at}malformed YAML: {problem}", source=source)
        self._init_args = ((problem,), {"line": line, "column": column, "source": source})


class MissingFieldError(InsertkitConfigError):
    """A required key is absent."""

    def __init__(self, path: str, expected: str, *, source: str | None = None) -> None:
        self.expected = expected
        super().__init__(f"required field is missing (expected {expected})", path=path, source=source)
        self._init_args = ((path, expected), {"source": source})


class ConfigTypeError(InsertkitConfigError):
    """A field has the wrong type (e.g. a string where a number in metres is expected)."""

    def __init__(self, path: str, value: Any, expected: str, *, source: str | None = None) -> None:
        self.value = value
        self.expected = expected
        super().__init__(
            f"got {quoted(value)} ({type(value).__name__}), expected {expected}", path=path, source=source
        )
        self._init_args = ((path, value, expected), {"source": source})


class UnknownNameError(InsertkitConfigError):
    """A name (rail, module, port, plug, cable, key) that is not one of the allowed names."""

    def __init__(self, path: str, value: Any, allowed: Sequence[str], *, source: str | None = None) -> None:
        self.value = value
        self.allowed = tuple(allowed)
        names = ", ".join(self.allowed) if self.allowed else "(none)"
        super().__init__(f"unknown name {quoted(value)}; allowed: {names}", path=path, source=source)
        self._init_args = ((path, value, allowed), {"source": source})


class OutOfRangeError(InsertkitConfigError):
    """A number outside its allowed closed interval [low, high] (``unit`` is "m", "rad" or "s")."""

    def __init__(
        self,
        path: str,
        value: float,
        low: float,
        high: float,
        unit: str,
        *,
        note: str = "",
        source: str | None = None,
    ) -> None:
        self.value = value
        self.low = low
        self.high = high
        self.unit = unit
        self.note = note
        rng = f"[{low:.6g}, {high:.6g}] {unit}"
        if unit == "rad":
            rng += f" ([{math.degrees(low):.4g}, {math.degrees(high):.4g}] deg)"
        detail = f"value {quoted(value)} {unit} is outside the allowed range {rng}"
        super().__init__(f"{detail}; {note}" if note else detail, path=path, source=source)
        self._init_args = ((path, value, low, high, unit), {"note": note, "source": source})


class InconsistentTaskError(InsertkitConfigError):
    """Each field is fine alone but they contradict each other (e.g. the task targets an absent module)."""

    def __init__(self, path: str, value: Any, expected: str, *, source: str | None = None) -> None:
        self.value = value
        self.expected = expected
        super().__init__(f"inconsistent value {quoted(value)}: {expected}", path=path, source=source)
        self._init_args = ((path, value, expected), {"source": source})
