"""Bad-input errors of calibration: each is an InsertkitError (the CLI prints one line, exit code 2), and
each message says what is missing or wrong and what would be right."""

from __future__ import annotations

from insertkit.errors import InsertkitError, one_line

MESSAGE_LIMIT = 600  # characters: a message quotes what it was given, never all of a garbled file


class CalibrationError(InsertkitError):
    """Base of calibration's bad-input errors; the message is one line, cut to ``MESSAGE_LIMIT``."""

    def __str__(self) -> str:
        return one_line(super().__str__(), MESSAGE_LIMIT)


class TargetDefinitionError(CalibrationError, ValueError):
    """A calibration target definition is malformed (unknown dictionary, marker larger than its square)."""


class CaptureSetError(CalibrationError, ValueError):
    """A capture-set folder is malformed: missing file, unknown format, bad pose, unreadable image."""


class PoseImageMismatchError(CaptureSetError):
    """The pose file and the images do not describe the same captures."""


class TooFewViewsError(CalibrationError, ValueError):
    """Too few usable views (board found with enough corners) to calibrate a camera."""


class DegenerateDataError(CalibrationError, ValueError):
    """The views do not constrain the solve (e.g. too little rotation between robot poses)."""


class CalibrationFileError(CalibrationError, ValueError):
    """A calibration YAML is malformed or of an unknown format."""


class ImageSizeMismatchError(CalibrationFileError):
    """A calibration file was made for another image size than the one the caller uses."""


class OutputExistsError(CalibrationError, FileExistsError):
    """An output folder already exists and would be overwritten."""
