"""Sensor faults injected into an episode's workcell, to show that a fault ends or degrades that trial with
a recorded reason and the batch goes on (`RunOptions(faults=...)`, `insertkit episode --inject ...`).

A fault is `KIND@T[:ARG]`: from T seconds of episode time on, a sensor reads wrong.

- `ft_nan@T`, `ft_inf@T`: every F/T reading (raw, so the tared one, the policy's observation and the
  scored force trace) is NaN / +inf from T on.
- `ft_spike@T[:NEWTONS]`: for `SPIKE_S` from T the F/T reading carries an extra force along the sensor's
  z axis (default `SPIKE_N`), as a cable snag or an electrical glitch gives.
- `camera_drop@T[:CAMERA]`: that wrist camera (default `center`) delivers no images from T on.
- `tracking_loss@T[:SECONDS]`: no wrist camera delivers an image for that long (default
  `TRACKING_LOSS_S`) from T: the port estimator gets no usable views.

The sensor's noise is still drawn, so the episode up to T is the one without the fault. A camera that
delivers no image is left out by the readers that can do without it (`insertkit.robot_io.live_cameras`: the tracker, the
in-hand plug pose); any other reader (a last-mile policy's image observation) gets `CameraDropoutError`.

Each fault's log (`FaultLog`) counts the readings it spoiled; `outcome()` puts it in the record with what
the trial did: `not reached` (no reading spoiled), `aborted` (unscored, or the policy raised), `recovered`
(the plug went into the target port anyway) or `degraded` (the trial ran to its end and did not).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from insertkit.errors import UsageError, quoted

FT_VALUES = {"ft_nan": math.nan, "ft_inf": math.inf}
CAMERAS = ("left", "center", "right")
SPIKE_S = 0.05  # s a spike lasts
SPIKE_N = 100.0  # N of a spike by default
TRACKING_LOSS_S = 2.0  # s without views by default
# kind -> (what its ARG is, its default); None: the kind takes no ARG.
ARGS: dict[str, tuple[str, Any] | None] = {
    "ft_nan": None,
    "ft_inf": None,
    "ft_spike": ("NEWTONS", SPIKE_N),
    "camera_drop": ("CAMERA", "center"),
    "tracking_loss": ("SECONDS", TRACKING_LOSS_S),
}
KINDS = tuple(ARGS)
USAGE = "ft_nan@2, ft_spike@3:150, camera_drop@0:left, tracking_loss@0:1.5"


class CameraDropoutError(RuntimeError):
    """A camera that delivers no image was read."""


@dataclass(frozen=True)
class Fault:
    kind: str
    at_s: float
    arg: Any = None  # the kind's ARG (ARGS), its default filled in

    def __str__(self) -> str:
        base = f"{self.kind}@{self.at_s:g}"
        if self.arg is None:
            return base
        return f"{base}:{self.arg:g}" if isinstance(self.arg, float) else f"{base}:{self.arg}"


def parse_fault(text: str) -> Fault:
    """`ft_nan@2.5` -> Fault("ft_nan", 2.5); `camera_drop@1:left` -> Fault("camera_drop", 1.0, "left");
    UsageError (one line) otherwise."""
    kind, sep, rest = text.partition("@")
    at, colon, raw_arg = rest.partition(":")
    at_s = _number(at)
    if kind not in ARGS or not sep or not math.isfinite(at_s) or at_s < 0:
        raise UsageError(
            f"--inject {quoted(text)}: use KIND@SECONDS[:ARG] with KIND one of {', '.join(KINDS)} ({USAGE})"
        )
    spec = ARGS[kind]
    if spec is None:
        if colon:
            raise UsageError(f"--inject {quoted(text)}: {kind} takes no :ARG (write {kind}@{at_s:g})")
        return Fault(kind, at_s)
    what, default = spec
    if not colon:
        return Fault(kind, at_s, default)
    if what == "CAMERA":
        if raw_arg not in CAMERAS:
            raise UsageError(f"--inject {quoted(text)}: CAMERA must be one of {', '.join(CAMERAS)}")
        return Fault(kind, at_s, raw_arg)
    value = _number(raw_arg)
    if not (math.isfinite(value) and value > 0):
        raise UsageError(f"--inject {quoted(text)}: {what} must be a finite number > 0 ({kind}@{at_s:g}:2)")
    return Fault(kind, at_s, value)


def _number(text: str) -> float:
    try:
        return float(text)
    except ValueError:
        return math.nan


@dataclass
class FaultLog:
    """One injected fault in one episode: how many readings it spoiled, from when."""

    fault: Fault
    readings: int = 0
    first_s: float | None = None

    def hit(self, t: float) -> None:
        self.readings += 1
        if self.first_s is None:
            self.first_s = t

    def active(self, t: float) -> bool:
        f = self.fault
        if f.kind == "ft_spike":
            return f.at_s <= t < f.at_s + SPIKE_S
        if f.kind == "tracking_loss":
            return f.at_s <= t < f.at_s + f.arg
        return t >= f.at_s

    def blinds(self, camera: str, t: float) -> bool:
        """This fault keeps `camera` from delivering an image at `t`."""
        f = self.fault
        hit = f.kind == "tracking_loss" or (f.kind == "camera_drop" and f.arg == camera)
        return hit and self.active(t)

    def outcome(self, record: Any, diagnostics: dict[str, Any]) -> dict[str, Any]:
        """This fault's entry in the record (`EpisodeRecord.faults`), from the finished record and the
        policy's diagnostics (the tracker's look-around and re-track, the pipeline's failure)."""
        if self.readings == 0:
            what = "not reached"
        elif record.status != "ok" or not record.policy_ok:
            what = "aborted"
        elif record.insertion_correct:
            what = "recovered"
        else:
            what = "degraded"
        entry = {
            "fault": str(self.fault),
            "outcome": what,
            "readings": self.readings,
            "first_s": None if self.first_s is None else round(self.first_s, 6),
            "reason": record.abort_reason if what == "aborted" else None,
        }
        if self.fault.kind in ("camera_drop", "tracking_loss") and self.readings:
            entry["tracker"] = _tracker_response(diagnostics)
        return entry


def _tracker_response(diag: dict[str, Any]) -> dict[str, Any]:
    """What the staged pipeline's tracker did (from its diagnostics; empty for policies without one)."""
    out: dict[str, Any] = {}
    if "failure" in diag:
        out["failure"] = diag["failure"]
    if "look_around" in diag:
        out["look_around_views"] = diag["look_around"]["views"]
        out["found"] = diag["look_around"]["found"]
    if "retrack" in diag:
        out["retrack_used"] = diag["retrack"].get("used")
        if diag["retrack"].get("why"):
            out["retrack_why"] = diag["retrack"]["why"]
    return out


def inject(cell: Any, faults: tuple[Fault, ...]) -> list[FaultLog]:
    """Wrap the cell's sensor reads (an instance attribute shadows the method; the class is untouched);
    the logs count what each fault spoiled."""
    logs = [FaultLog(f) for f in faults]
    ft = [g for g in logs if g.fault.kind in FT_VALUES or g.fault.kind == "ft_spike"]
    cams = [g for g in logs if g.fault.kind in ("camera_drop", "tracking_loss")]
    if ft:
        _wrap_ft(cell, ft)
    if cams:
        _wrap_cameras(cell, cams)
    return logs


def _wrap_ft(cell: Any, logs: list[FaultLog]) -> None:
    raw = cell.ft_raw

    def faulty() -> np.ndarray:
        w, t = raw(), cell.time
        for g in logs:
            if g.active(t):
                g.hit(t)
                if g.fault.kind == "ft_spike":
                    w[2] += g.fault.arg
                else:
                    w[:] = FT_VALUES[g.fault.kind]
        return w

    cell.ft_raw = faulty


def _wrap_cameras(cell: Any, logs: list[FaultLog]) -> None:
    render = cell.render

    def camera_live(name: str) -> bool:
        t = cell.time
        blinding = [g for g in logs if g.blinds(name, t)]
        for g in blinding:
            g.hit(t)
        return not blinding

    def faulty(camera: str, *args: Any, **kwargs: Any) -> np.ndarray:
        if camera in CAMERAS and not camera_live(camera):
            raise CameraDropoutError(f"camera {camera!r} delivers no images (injected fault)")
        return render(camera, *args, **kwargs)

    cell.camera_live, cell.render = camera_live, faulty
