"""Sensor faults injected into an episode's workcell, to show that a fault ends that trial with a recorded
reason and the batch goes on (`RunOptions(faults=...)`, `insertkit episode --inject ft_nan@2.0`).

A fault is `KIND@T`: from T seconds of episode time on, the sensor reads wrong. `ft_nan`: every F/T
reading (raw, so the tared one, the policy's observation and the scored force trace) is NaN; `ft_inf`:
+inf. The sensor's noise is still drawn, so the episode up to T is the one without the fault.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from insertkit.errors import UsageError

FT_VALUES = {"ft_nan": math.nan, "ft_inf": math.inf}
KINDS = tuple(FT_VALUES)


@dataclass(frozen=True)
class Fault:
    kind: str
    at_s: float

    def __str__(self) -> str:
        return f"{self.kind}@{self.at_s:g}"


def parse_fault(text: str) -> Fault:
    """`ft_nan@2.5` -> Fault("ft_nan", 2.5); UsageError (one line) otherwise."""
    kind, sep, at = text.partition("@")
    try:
        at_s = float(at)
    except ValueError:
        at_s = math.nan
    if kind not in KINDS or not sep or not math.isfinite(at_s) or at_s < 0:
        raise UsageError(
            f"--inject {text!r}: use KIND@SECONDS with KIND one of {', '.join(KINDS)} (ft_nan@2)"
        )
    return Fault(kind, at_s)


def inject(cell: Any, faults: tuple[Fault, ...]) -> None:
    """Wrap the cell's sensor reads (an instance attribute shadows the method; the class is untouched)."""
    for fault in faults:
        raw, value, at = cell.ft_raw, FT_VALUES[fault.kind], fault.at_s

        def faulty(raw: Any = raw, value: float = value, at: float = at) -> np.ndarray:
            w = raw()
            if cell.time >= at:
                w[:] = value
            return w

        cell.ft_raw = faulty
