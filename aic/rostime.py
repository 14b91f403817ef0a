"""Stand-ins for `rclpy.time.Time`, `rclpy.duration.Duration` and the node's clock.

Integer nanoseconds as rclpy keeps them; `Time - Time` is a `Duration`, `Time + Duration` a `Time`,
both compare, `to_msg()` gives `builtin_interfaces` messages. The clock is the simulated one: `now()`
reads the challenge's sim time (since the simulator launched) and `sleep_for(d)` runs the cell for `d`
(`SimClock`, built by the bridge).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, cast

S_TO_NS = 1_000_000_000


class Duration:
    def __init__(self, *, seconds: float = 0, nanoseconds: int = 0) -> None:
        self._nanoseconds = round(seconds * S_TO_NS) + int(nanoseconds)

    @property
    def nanoseconds(self) -> int:
        return self._nanoseconds

    def to_msg(self, msg_class: Any = None) -> Any:
        sec, nsec = divmod(self._nanoseconds, S_TO_NS)
        return _msg(msg_class, "Duration", sec, nsec)

    @classmethod
    def from_msg(cls, msg: Any) -> Duration:
        return cls(seconds=msg.sec, nanoseconds=msg.nanosec)

    def __eq__(self, other: object) -> bool:
        return isinstance(other, Duration) and self._nanoseconds == other._nanoseconds

    def __lt__(self, other: Duration) -> bool:
        return self._nanoseconds < _ns(other, Duration)

    def __le__(self, other: Duration) -> bool:
        return self._nanoseconds <= _ns(other, Duration)

    def __gt__(self, other: Duration) -> bool:
        return self._nanoseconds > _ns(other, Duration)

    def __ge__(self, other: Duration) -> bool:
        return self._nanoseconds >= _ns(other, Duration)

    def __hash__(self) -> int:
        return hash(self._nanoseconds)

    def __repr__(self) -> str:
        return f"Duration(nanoseconds={self._nanoseconds})"


class Time:
    def __init__(self, *, seconds: float = 0, nanoseconds: int = 0, clock_type: Any = None) -> None:
        ns = round(seconds * S_TO_NS) + int(nanoseconds)
        if ns < 0:
            raise ValueError("Time must not be negative (rclpy refuses it too)")
        self._nanoseconds = ns
        self.clock_type = clock_type

    @property
    def nanoseconds(self) -> int:
        return self._nanoseconds

    def seconds_nanoseconds(self) -> tuple[int, int]:
        return divmod(self._nanoseconds, S_TO_NS)

    def to_msg(self, msg_class: Any = None) -> Any:
        sec, nsec = self.seconds_nanoseconds()
        return _msg(msg_class, "Time", sec, nsec)

    @classmethod
    def from_msg(cls, msg: Any, clock_type: Any = None) -> Time:
        return cls(seconds=msg.sec, nanoseconds=msg.nanosec, clock_type=clock_type)

    def __sub__(self, other: Any) -> Any:
        if isinstance(other, Time):
            return Duration(nanoseconds=self._nanoseconds - other._nanoseconds)
        if isinstance(other, Duration):
            return Time(nanoseconds=self._nanoseconds - other.nanoseconds, clock_type=self.clock_type)
        return NotImplemented

    def __add__(self, other: Any) -> Time:
        if isinstance(other, Duration):
            return Time(nanoseconds=self._nanoseconds + other.nanoseconds, clock_type=self.clock_type)
        return NotImplemented

    __radd__ = __add__

    def __eq__(self, other: object) -> bool:
        return isinstance(other, Time) and self._nanoseconds == other._nanoseconds

    def __lt__(self, other: Time) -> bool:
        return self._nanoseconds < _ns(other, Time)

    def __le__(self, other: Time) -> bool:
        return self._nanoseconds <= _ns(other, Time)

    def __gt__(self, other: Time) -> bool:
        return self._nanoseconds > _ns(other, Time)

    def __ge__(self, other: Time) -> bool:
        return self._nanoseconds >= _ns(other, Time)

    def __hash__(self) -> int:
        return hash(self._nanoseconds)

    def __repr__(self) -> str:
        return f"Time(nanoseconds={self._nanoseconds})"


def _ns(other: Any, kind: type) -> int:
    if not isinstance(other, kind):
        raise TypeError(
            f"can compare a {kind.__name__} only with a {kind.__name__}, not {type(other).__name__}"
        )
    return cast(Any, other).nanoseconds


def _msg(msg_class: Any, name: str, sec: int, nsec: int) -> Any:
    """A builtin_interfaces message: imported when called, so inside a run it is the stand-in the
    policy sees (the same class), and outside one it is whatever the environment provides."""
    if msg_class is None:
        import builtin_interfaces.msg

        msg_class = getattr(builtin_interfaces.msg, name)
    return msg_class(sec=int(sec), nanosec=int(nsec))


@dataclass
class SimClock:
    """The node's clock: `now()` is the bridge's sim time, `sleep_for(d)` runs the cell for `d`."""

    now_s: Callable[[], float]
    advance: Callable[[float], None]

    def now(self) -> Time:
        return Time(nanoseconds=round(self.now_s() * S_TO_NS))

    def sleep_for(self, duration: Duration | float) -> bool:
        seconds = duration.nanoseconds / S_TO_NS if isinstance(duration, Duration) else float(duration)
        if seconds > 0:
            self.advance(seconds)
        return True

    def sleep_until(self, until: Time) -> bool:
        return self.sleep_for((until.nanoseconds - self.now().nanoseconds) / S_TO_NS)
