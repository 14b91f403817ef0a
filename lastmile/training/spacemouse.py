"""A 3Dconnexion SpaceMouse over HID as a teleoperation source: its reports parsed here, not by a driver.

The device sends input reports of 7 or 13 bytes, little-endian signed 16-bit axes, full deflection
about +-350 counts:
- report 0x01: translation x, y, z (older devices: SpaceNavigator, SpaceMouse Pro); on newer ones
  (SpaceMouse Compact / Wireless, vendor 0x256f) 12 bytes: translation then rotation rx, ry, rz;
- report 0x02: rotation rx, ry, rz (older devices);
- report 0x03: the button bitmask (bit 0 the left button, bit 1 the right one).
The HID frame is x right, y toward the operator, z down; `DEVICE_T_HID` turns it into x right,
y forward, z up, and `tcp_R_device` (a cell's calibration, identity by default) into the TCP frame.

`hid_reader` opens the device with `hidapi` (`pip install hidapi`, imported only when called);
`ReplayReader` replays a recorded report stream (`parse_report_log`), so the same parsing code runs in
tests without a device.
"""

from __future__ import annotations

import struct
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from insertkit.lastmile.training.teleop import TeleopCommand, TeleopError

VENDOR_IDS = (0x046D, 0x256F)  # Logitech (older 3Dconnexion devices), 3Dconnexion
FULL_SCALE = 350.0  # counts at full deflection
# HID frame (right, toward the operator, down) -> device frame (right, forward, up): a half turn about x.
DEVICE_T_HID = np.diag([1.0, -1.0, -1.0])


class SpaceMouseError(TeleopError):
    """A report that is not a SpaceMouse report, or no device / no hidapi."""


@dataclass
class SpaceMouseState:
    translation: NDArray[np.float64]  # counts, HID frame
    rotation: NDArray[np.float64]
    buttons: int = 0


def parse_report(report: bytes, state: SpaceMouseState) -> None:
    """Update `state` with one input report (unknown report ids are ignored, as the device sends
    battery and LED reports too; a known id of the wrong length is an error)."""
    if not report:
        return
    rid, body = report[0], bytes(report[1:])
    if rid == 0x01 and len(body) >= 12:
        vals = struct.unpack("<6h", body[:12])
        state.translation, state.rotation = np.array(vals[:3], float), np.array(vals[3:], float)
    elif rid in (0x01, 0x02):
        if len(body) < 6:
            raise SpaceMouseError(f"SpaceMouse report 0x{rid:02x} has {len(body)} bytes, 6 or 12 expected")
        axes = np.array(struct.unpack("<3h", body[:6]), float)
        if rid == 0x01:
            state.translation = axes
        else:
            state.rotation = axes
    elif rid == 0x03:
        state.buttons = int.from_bytes(body[:2].ljust(2, b"\0"), "little")


class SpaceMouseSource:
    """Polls `read()` (one report per call, b"" or None when none is pending) until drained; the twist
    is the latest deflection over `full_scale`, in the TCP frame; the deadman is `deadman_button`."""

    def __init__(
        self,
        read: Callable[[], bytes | None],
        tcp_R_device: NDArray[np.float64] | None = None,
        deadman_button: int = 0,
        full_scale: float = FULL_SCALE,
        max_reports: int = 256,
    ) -> None:
        R = np.eye(3) if tcp_R_device is None else np.asarray(tcp_R_device, float)
        if R.shape != (3, 3) or not np.allclose(R @ R.T, np.eye(3), atol=1e-6) or np.linalg.det(R) < 0:
            raise SpaceMouseError("SpaceMouseSource.tcp_R_device must be a 3x3 rotation matrix")
        if not 0 <= deadman_button < 16:
            raise SpaceMouseError(f"SpaceMouseSource.deadman_button {deadman_button}: use a bit 0..15")
        self.read, self.R, self.deadman_button = read, R @ DEVICE_T_HID, deadman_button
        self.full_scale, self.max_reports = float(full_scale), max_reports
        self.state = SpaceMouseState(np.zeros(3), np.zeros(3))

    def poll(self) -> TeleopCommand:
        for _ in range(
            self.max_reports
        ):  # bounded: a device streaming faster than we poll cannot hang a step
            report = self.read()
            if not report:
                break
            parse_report(bytes(report), self.state)
        t = self.R @ self.state.translation / self.full_scale
        r = self.R @ self.state.rotation / self.full_scale
        twist = np.clip(np.concatenate([t, r]), -1.0, 1.0)
        return TeleopCommand(twist, bool(self.state.buttons >> self.deadman_button & 1))


# --- report streams --------------------------------------------------------------------------------------
def parse_report_log(path: str | Path) -> list[list[bytes]]:
    """A recorded stream: one line per poll, its reports as hex separated by spaces ('-' for none);
    '#' starts a comment."""
    polls: list[list[bytes]] = []
    for n, line in enumerate(Path(path).read_text().splitlines(), 1):
        line = line.split("#", 1)[0].strip()
        if not line:
            continue
        try:
            polls.append([] if line == "-" else [bytes.fromhex(tok) for tok in line.split()])
        except ValueError:
            raise SpaceMouseError(f"{path}:{n}: not hex report bytes: {line[:60]!r}") from None
    return polls


class ReplayReader:
    """A `read()` over recorded polls: each `poll` of the source drains one recorded poll's reports."""

    def __init__(self, polls: Sequence[Sequence[bytes]]) -> None:
        self.polls = [list(p) for p in polls]
        self.i = 0  # the next recorded poll
        self.pending: list[bytes] | None = None  # the reports of the poll being drained

    def __call__(self) -> bytes:
        if self.pending is None:
            self.pending = self.polls[self.i] if self.i < len(self.polls) else []
            self.i += 1
        if self.pending:
            return self.pending.pop(0)
        self.pending = None  # drained: the next read starts the next recorded poll
        return b""


def hid_reader(vendor_id: int | None = None, product_id: int | None = None) -> Callable[[], bytes]:
    """A non-blocking `read()` of the first SpaceMouse found (or the given ids) through hidapi."""
    try:
        import hid  # hidapi: only a cell with a device needs it
    except ImportError:
        raise SpaceMouseError("reading a SpaceMouse needs hidapi: pip install hidapi") from None
    found = [
        d
        for d in hid.enumerate()
        if ((vendor_id is None and d["vendor_id"] in VENDOR_IDS) or d["vendor_id"] == vendor_id)
        and (product_id is None or d["product_id"] == product_id)
    ]
    if not found:
        raise SpaceMouseError("no SpaceMouse on HID (vendor 0x046d or 0x256f); plug it in or pass the ids")
    dev = hid.device()
    dev.open_path(found[0]["path"])
    dev.set_nonblocking(1)
    return lambda: bytes(dev.read(64))


__all__ = [
    "FULL_SCALE",
    "VENDOR_IDS",
    "ReplayReader",
    "SpaceMouseError",
    "SpaceMouseSource",
    "SpaceMouseState",
    "hid_reader",
    "parse_report",
    "parse_report_log",
]
