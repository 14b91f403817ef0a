"""The tracker's bad-input errors: each is an InsertkitError, so the CLI prints one line and exits 2."""

from __future__ import annotations

from insertkit.errors import InsertkitError


class TrackerError(InsertkitError):
    """Base class of the tracker's bad-input errors."""


class CalibrationMismatchError(TrackerError, ValueError):
    """The calibration does not describe the cameras or image size the tracker is given."""


class DetectionError(TrackerError, ValueError):
    """A detection is malformed (unknown keypoint name, non-finite pixel, bad sigma)."""


class UnknownTargetError(TrackerError, KeyError):
    """The task names a module or port that is not on the board (or was not found)."""

    def __str__(self) -> str:  # KeyError quotes its message; show it plainly
        return str(self.args[0]) if self.args else ""


class CheckpointError(TrackerError, ValueError):
    """A detector checkpoint is missing, for another catalogue, or for another network."""


__all__ = [
    "CalibrationMismatchError",
    "CheckpointError",
    "DetectionError",
    "TrackerError",
    "UnknownTargetError",
]
