"""The stand-in of the `aic_model` node a policy is constructed with (`Policy(parent_node)`).

What a policy may use of it: `get_logger()`, `get_clock()` (the simulated clock) and `_tf_buffer`
(`tf2_ros.Buffer`; it holds the ground-truth frames only in a `--ground-truth` run, none otherwise). It
holds no reference to the cell: every other attribute is the logger's lines and the clock's two callables.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from insertkit.aic.rostime import SimClock
from insertkit.aic.tf import Buffer

LEVELS = ("debug", "info", "warn", "error", "fatal")


@dataclass
class PolicyLogger:
    """rclpy's logger methods; each line is kept with the simulated time, echoed when `echo`."""

    now_s: Any
    echo: bool = False
    lines: list[tuple[float, str, str]] = field(default_factory=list)
    max_lines: int = 20000  # a chatty policy (CheatCode logs every step) stays bounded

    def _log(self, level: str, message: Any) -> bool:
        t = float(self.now_s())
        if len(self.lines) < self.max_lines:
            self.lines.append((t, level, str(message)))
        if self.echo:
            print(f"[{level.upper()}] [{t:8.3f}] [aic_model]: {message}", flush=True)
        return True

    def debug(self, message: Any, **_: Any) -> bool:
        return self._log("debug", message)

    def info(self, message: Any, **_: Any) -> bool:
        return self._log("info", message)

    def warn(self, message: Any, **_: Any) -> bool:
        return self._log("warn", message)

    warning = warn

    def error(self, message: Any, **_: Any) -> bool:
        return self._log("error", message)

    def fatal(self, message: Any, **_: Any) -> bool:
        return self._log("fatal", message)

    def text(self) -> str:
        return "".join(f"[{level.upper()}] [{t:.3f}] {msg}\n" for t, level, msg in self.lines)


class AicNode:
    """`get_logger`, `get_clock`, `_tf_buffer`: what the challenge's node gives a policy."""

    def __init__(self, clock: SimClock, logger: PolicyLogger, tf_buffer: Buffer) -> None:
        self._clock = clock
        self._logger = logger
        self._tf_buffer = tf_buffer

    def get_logger(self) -> PolicyLogger:
        return self._logger

    def get_clock(self) -> SimClock:
        return self._clock

    def get_name(self) -> str:
        return "aic_model"
