"""What the tracker checks of its inputs before using them: images and detections from the calibrated
cameras, at the calibrated size. A mismatch raises ``CalibrationMismatchError`` saying what would fit."""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np
from numpy.typing import NDArray

from insertkit.calib.camera import CameraModel
from insertkit.tracker.detection import Detection
from insertkit.tracker.errors import CalibrationMismatchError


def check_images(images: Mapping[str, NDArray], cameras: Mapping[str, CameraModel]) -> None:
    """Every image is from a calibrated camera, at the calibrated size."""
    for name, img in images.items():
        if name not in cameras:
            raise CalibrationMismatchError(
                f"image from camera {name!r}, but the calibration has only {sorted(cameras)}; "
                "pass a calibration that covers every camera you stream"
            )
        cam = cameras[name]
        h, w = np.asarray(img).shape[:2]
        if (w, h) != (cam.width, cam.height):
            raise CalibrationMismatchError(
                f"camera {name!r}: image is {w}x{h} but the calibration is for {cam.width}x{cam.height}; "
                "calibrate at this resolution or scale the calibration (CameraModel.scaled)"
            )


def check_detections(dets: Mapping[str, Detection], cameras: Mapping[str, CameraModel]) -> None:
    """Every detection set is from a calibrated camera, keyed by its own name, inside its image."""
    for name, d in dets.items():
        if name not in cameras:
            raise CalibrationMismatchError(
                f"detections for camera {name!r}, but the calibration has only {sorted(cameras)}"
            )
        if d.camera != name:
            raise CalibrationMismatchError(f"detections keyed {name!r} say they are from {d.camera!r}")
        cam = cameras[name]
        if len(d) and (
            np.any(d.uv < -0.5 - 1.0)
            or np.any(d.uv[:, 0] > cam.width - 0.5 + 1.0)
            or np.any(d.uv[:, 1] > cam.height - 0.5 + 1.0)
        ):
            raise CalibrationMismatchError(
                f"camera {name!r}: detections fall outside the calibrated {cam.width}x{cam.height} image; "
                "were they made at another resolution?"
            )
