"""Where the tracker's camera models come from: one function, so switching sources is one line."""

from __future__ import annotations

import os
from collections.abc import Iterable

from insertkit.calib.camera import CAMERA_NAMES, CameraModel, nominal_rig
from insertkit.tracker.errors import CalibrationMismatchError


def tracker_cameras(
    path: str | os.PathLike[str] | None = None,
    expect_size: tuple[int, int] | None = None,
    expect_names: Iterable[str] = CAMERA_NAMES,
    scale: float = 1.0,
) -> dict[str, CameraModel]:
    """The calibration file at ``path`` (``calib.io.load_calibration``), or without one the workcell's true
    rig (``nominal_rig(scale)``). ``expect_size`` is the (width, height) of the images the tracker will get;
    a file for other cameras or another image size raises a one-line error that says what to do."""
    if path is None:
        cams = nominal_rig(scale)
    else:
        from insertkit.calib.io import load_calibration

        cams = load_calibration(path, expect_size).cameras
    names = tuple(expect_names)
    missing = [n for n in names if n not in cams]
    if missing:
        raise CalibrationMismatchError(
            f"{path or 'nominal rig'}: no calibration for camera(s) {missing}; it has {sorted(cams)}. "
            f"The tracker needs {list(names)}: calibrate those cameras (`insertkit calibrate ...`)"
        )
    if expect_size is not None:
        for n in names:
            c = cams[n]
            if (c.width, c.height) != tuple(expect_size):
                raise CalibrationMismatchError(
                    f"{path or 'nominal rig'}: camera {n!r} is calibrated for {c.width}x{c.height}, the images "
                    f"are {expect_size[0]}x{expect_size[1]}; recalibrate or scale the model (CameraModel.scaled)"
                )
    for n in names:
        if cams[n].distortion_model != "plumb_bob":
            # triangulation and the graph use GTSAM's Cal3DS2, which has no k3 or rational terms
            raise CalibrationMismatchError(
                f"{path}: camera {n!r} has the {cams[n].distortion_model} distortion model; the tracker "
                "uses k1 k2 p1 p2 only: recalibrate with `insertkit calibrate run --distortion plumb_bob`"
            )
    return {n: cams[n] for n in names}


__all__ = ["tracker_cameras"]
