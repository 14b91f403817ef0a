"""Key-event hooks for `KeyboardSource` on a real cell: a Linux input device, or the terminal.

- `EvdevEvents(path)` reads a keyboard's `/dev/input/event*` node without a driver or a package: the
  kernel's `struct input_event` records (`parse_input_events`), with real press and release events,
  so the deadman drops the moment its key is let go. Reading the node needs the `input` group (or
  root); the error says so.
- `TerminalEvents(stream)` reads keys typed in a terminal (cbreak mode, no echo). A terminal sends
  presses only, repeated while a key is held, so a key counts as held until `hold_s` passes without a
  repeat: releasing the deadman stops the operator's motion up to `hold_s` late (longer than the
  keyboard's auto-repeat delay, typically 0.25-0.6 s). Prefer `EvdevEvents` where it can be opened.

Both are callables returning the `KeyEvent`s since the last call, what `KeyboardSource(events)` polls.
A recorded event stream replays through `parse_input_events` in tests, so the parsing code that runs
on a cell is the code that is tested.
"""

from __future__ import annotations

import os
import select
import struct
import time
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import IO

from insertkit.lastmile.training.teleop import KeyEvent, TeleopError

# struct input_event on 64-bit Linux: struct timeval (two longs), __u16 type, __u16 code, __s32 value
INPUT_EVENT = struct.Struct("llHHi")
EV_KEY = 1
# value of an EV_KEY event: 0 release, 1 press, 2 auto-repeat (the key is still held: nothing changes)
KEY_RELEASE, KEY_PRESS = 0, 1

# Linux key codes (linux/input-event-codes.h) of the keys the default keymap and deadman use.
KEY_CODES: Mapping[int, str] = {
    16: "q",
    17: "w",
    18: "e",
    22: "u",
    23: "i",
    24: "o",
    30: "a",
    31: "s",
    32: "d",
    36: "j",
    37: "k",
    38: "l",
    57: "space",
}


def parse_input_events(data: bytes, key_codes: Mapping[int, str] = KEY_CODES) -> tuple[list[KeyEvent], bytes]:
    """The key presses and releases in `data` (whole `input_event` records) and the bytes left over
    (a partial record a non-blocking read cut, to prepend to the next read). Other event types (sync,
    LEDs, scan codes), auto-repeats and keys not in `key_codes` are skipped."""
    n = len(data) - len(data) % INPUT_EVENT.size
    events = []
    for _sec, _usec, kind, code, value in INPUT_EVENT.iter_unpack(data[:n]):
        if kind == EV_KEY and value in (KEY_RELEASE, KEY_PRESS) and code in key_codes:
            events.append(KeyEvent(key_codes[code], value == KEY_PRESS))
    return events, bytes(data[n:])


class EvdevEvents:
    """Key events from a Linux input device node (`/dev/input/eventN`, or any readable file
    descriptor that carries `input_event` records, e.g. a pipe in tests)."""

    def __init__(self, path: str | os.PathLike[str] | int, key_codes: Mapping[int, str] = KEY_CODES) -> None:
        self.key_codes = dict(key_codes)
        self._tail = b""
        if isinstance(path, int):
            self.fd = path
            os.set_blocking(self.fd, False)
            return
        p = Path(path)
        try:
            self.fd = os.open(p, os.O_RDONLY | os.O_NONBLOCK)
        except FileNotFoundError:
            raise TeleopError(
                f"keyboard device {p}: no such file; list the keyboards with `ls -l /dev/input/by-id/*kbd*`"
            ) from None
        except PermissionError:
            raise TeleopError(
                f"keyboard device {p}: permission denied; add the user to the `input` group "
                "(`sudo usermod -aG input $USER`, then log in again)"
            ) from None

    def __call__(self) -> list[KeyEvent]:
        chunks = [self._tail]
        while True:
            try:
                chunk = os.read(self.fd, 64 * INPUT_EVENT.size)
            except BlockingIOError:
                break
            if not chunk:
                break
            chunks.append(chunk)
        events, self._tail = parse_input_events(b"".join(chunks), self.key_codes)
        return events

    def close(self) -> None:
        os.close(self.fd)


class TerminalEvents:
    """Key events from characters typed in a terminal (see the module docstring for the hold rule).
    `clock` is injectable for tests; the terminal's mode is restored by `close` (or on exit from a
    `with` block)."""

    def __init__(
        self,
        stream: IO[str] | IO[bytes] | int,
        hold_s: float = 0.6,
        clock: Callable[[], float] = time.monotonic,
        raw_mode: bool = True,
    ) -> None:
        if not hold_s > 0:
            raise TeleopError(f"TerminalEvents.hold_s must be > 0 (seconds), got {hold_s}")
        self.fd = stream if isinstance(stream, int) else stream.fileno()
        self.hold_s, self.clock = hold_s, clock
        self.last_seen: dict[str, float] = {}
        self._saved = None
        if raw_mode and os.isatty(self.fd):
            import termios
            import tty

            self._saved = termios.tcgetattr(self.fd)
            tty.setcbreak(self.fd)

    def _read(self) -> str:
        text = []
        while select.select([self.fd], [], [], 0)[0]:
            chunk = os.read(self.fd, 1024)
            if not chunk:
                break
            text.append(chunk.decode("utf-8", "replace"))
        return "".join(text)

    def __call__(self) -> list[KeyEvent]:
        now = self.clock()
        events = []
        for ch in self._read():
            key = "space" if ch == " " else ch.lower()
            if key not in self.last_seen:
                events.append(KeyEvent(key, True))
            self.last_seen[key] = now
        for key, seen in list(self.last_seen.items()):
            if now - seen > self.hold_s:
                del self.last_seen[key]
                events.append(KeyEvent(key, False))
        return events

    def close(self) -> None:
        if self._saved is not None:
            import termios

            termios.tcsetattr(self.fd, termios.TCSADRAIN, self._saved)
            self._saved = None

    def __enter__(self) -> TerminalEvents:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


__all__ = ["EV_KEY", "INPUT_EVENT", "KEY_CODES", "EvdevEvents", "TerminalEvents", "parse_input_events"]
