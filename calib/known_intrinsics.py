"""Known intrinsics for `calibrate run --intrinsics`: read from an insertkit calibration, an OpenCV
FileStorage YAML (camera_matrix, distortion_coefficients, image_width/height) or a ROS camera_info YAML,
then held fixed or used as a Gaussian prior with a stated uncertainty (the file's covariance, or the
sigmas given on the command line)."""

from __future__ import annotations

import os
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import yaml
from numpy.typing import NDArray

from insertkit.calib.camera import DISTORTION_TERMS, distortion_model
from insertkit.calib.errors import CalibrationFileError, ImageSizeMismatchError

MODES = ("fixed", "prior")


@dataclass(frozen=True)
class KnownIntrinsics:
    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float
    dist: tuple[float, ...]  # OpenCV order, the model's terms (camera.DISTORTION_TERMS)
    source: str  # the file and its format
    # 1-sigmas stated by the file (fx fy cx cy px, then the dist terms), None when it states none
    file_sigma: tuple[float, ...] | None = None
    mode: str = "fixed"
    sigma: tuple[float, ...] | None = None  # the prior's 1-sigmas (as file_sigma) when mode == prior
    sigma_from: str = ""  # "the file" or "options"

    @property
    def K(self) -> NDArray[np.float64]:
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    def cal9(self) -> NDArray[np.float64]:
        return np.array([self.fx, self.fy, 0.0, self.cx, self.cy, *self.dist])

    def prior_sigma9(self) -> NDArray[np.float64]:
        s = np.asarray(self.sigma, dtype=float)
        return np.array([s[0], s[1], 1.0, s[2], s[3], *s[4:8]])

    @property
    def distortion_model(self) -> str:
        return distortion_model(self.dist)

    def describe(self) -> str:
        if self.mode == "fixed":
            return f"fixed from {self.source}"
        s = self.sigma or ()
        terms = " ".join(DISTORTION_TERMS[self.distortion_model])
        return (
            f"prior from {self.source} (1-sigma f {s[0]:.3g}/{s[1]:.3g} px, c {s[2]:.3g}/{s[3]:.3g} px, "
            f"{terms} {', '.join(f'{v:.3g}' for v in s[4:])}; from {self.sigma_from})"
        )


def _dist(coeffs: Any, where: str) -> tuple[float, ...]:
    """OpenCV distortion coefficients as the smallest model holding every nonzero term: plumb_bob (4),
    k3 (5) or rational (8); thin-prism and tilt terms (beyond 8) are refused."""
    d = np.asarray(coeffs, dtype=float).reshape(-1)
    if d.size < 4 or not np.isfinite(d).all():
        raise CalibrationFileError(
            f"{where}: distortion needs at least k1 k2 p1 p2 (finite), got {d.tolist()}"
        )
    if np.any(np.abs(d[8:]) > 1e-12):
        raise CalibrationFileError(
            f"{where}: distortion terms beyond the rational model's 8 ({d[8:].tolist()}: thin prism or tilt) "
            "cannot be represented; recalibrate with --intrinsics left out"
        )
    n = 8 if np.any(np.abs(d[5:8]) > 1e-12) else 5 if d.size > 4 and abs(d[4]) > 1e-12 else 4
    return tuple(float(v) for v in np.r_[d, np.zeros(8)][:n])


def _K(m: Any, where: str) -> NDArray[np.float64]:
    try:
        K = np.asarray(m, dtype=float).reshape(3, 3)
    except (TypeError, ValueError):
        raise CalibrationFileError(f"{where}: camera matrix must have 9 numbers") from None
    if not np.isfinite(K).all() or K[0, 0] <= 0 or K[1, 1] <= 0 or abs(K[0, 1]) > 1e-9:
        raise CalibrationFileError(
            f"{where}: camera matrix needs positive fx, fy and no skew, got {K.tolist()}"
        )
    return K


def _from_ros(d: dict, path: Path) -> KnownIntrinsics:
    where = f"{path} (ROS camera_info)"
    try:
        K = _K(d["camera_matrix"]["data"], where)
        dist = d["distortion_coefficients"]["data"]
        w, h = int(d["image_width"]), int(d["image_height"])
    except (KeyError, TypeError, ValueError):
        raise CalibrationFileError(
            f"{where}: needs image_width, image_height, camera_matrix.data and distortion_coefficients.data"
        ) from None
    model = d.get("distortion_model", "plumb_bob")
    if model not in ("plumb_bob", "rational_polynomial"):
        raise CalibrationFileError(
            f"{where}: distortion_model {model!r}; use plumb_bob or rational_polynomial"
        )
    return KnownIntrinsics(
        w, h, K[0, 0], K[1, 1], K[0, 2], K[1, 2], _dist(dist, where), f"{path} (ROS camera_info)"
    )


def _from_opencv(path: Path) -> KnownIntrinsics:
    where = f"{path} (OpenCV FileStorage)"
    fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_READ)
    try:
        if not fs.isOpened():
            raise CalibrationFileError(f"{where}: OpenCV cannot read it")

        def node(*names: str):
            for n in names:
                nd = fs.getNode(n)
                if not nd.empty():
                    return nd
            return None

        K_n = node("camera_matrix", "cameraMatrix", "K")
        d_n = node("distortion_coefficients", "dist_coeffs", "distCoeffs", "D")
        w_n, h_n = node("image_width"), node("image_height")
        if K_n is None or d_n is None or w_n is None or h_n is None:
            raise CalibrationFileError(
                f"{where}: needs camera_matrix, distortion_coefficients, image_width and image_height"
            )
        K = _K(K_n.mat(), where)
        return KnownIntrinsics(
            int(w_n.real()),
            int(h_n.real()),
            K[0, 0],
            K[1, 1],
            K[0, 2],
            K[1, 2],
            _dist(d_n.mat(), where),
            where,
        )
    finally:
        fs.release()


def _from_insertkit(path: Path, camera: str) -> KnownIntrinsics:
    from insertkit.calib.io import load_calibration

    cal = load_calibration(path)
    if camera not in cal.cameras:
        raise CalibrationFileError(f"{path}: no camera {camera!r}; the file has {sorted(cal.cameras)}")
    c = cal.cameras[camera]
    sig = None
    if camera in cal.covariances:
        s = cal.covariances[camera].sigmas()
        sig = tuple(s[k] for k in ("fx", "fy", "cx", "cy", *DISTORTION_TERMS[c.distortion_model]))
    return KnownIntrinsics(
        c.width, c.height, c.fx, c.fy, c.cx, c.cy, tuple(c.dist), f"{path} (insertkit calibration)", sig
    )


def load_intrinsics(path: str | os.PathLike[str], camera: str) -> KnownIntrinsics:
    """The intrinsics of `camera` from a file in any of the three formats (recognised by its content)."""
    path = Path(path)
    if not path.is_file():
        raise CalibrationFileError(f"{path}: no such intrinsics file")
    try:
        text = path.read_text(encoding="utf-8")
    except UnicodeDecodeError:
        raise CalibrationFileError(f"{path}: not a text file") from None
    if text.lstrip().startswith("%YAML"):  # OpenCV FileStorage's header (PyYAML cannot read its tags)
        return _from_opencv(path)
    try:
        d = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise CalibrationFileError(f"{path}: not valid YAML ({exc.__class__.__name__})") from None
    if isinstance(d, dict) and str(d.get("format", "")).startswith("insertkit-calibration/"):
        return _from_insertkit(path, camera)
    if isinstance(d, dict) and "camera_matrix" in d and "distortion_coefficients" in d:
        return _from_ros(d, path)
    raise CalibrationFileError(
        f"{path}: not an insertkit calibration, an OpenCV FileStorage YAML or a ROS camera_info YAML"
    )


def with_mode(
    k: KnownIntrinsics,
    mode: str,
    image_size: tuple[int, int],
    camera: str,
    sigma_px: float | None = None,
    sigma_dist: float | None = None,
) -> KnownIntrinsics:
    """Check the image size and set how the intrinsics are used; a prior needs a stated uncertainty:
    the options' sigmas when given, else the file's."""
    if mode not in MODES:
        raise CalibrationFileError(f"--intrinsics-mode {mode!r}: use one of {list(MODES)}")
    if (k.width, k.height) != tuple(image_size):
        raise ImageSizeMismatchError(
            f"{k.source}: intrinsics for {k.width}x{k.height} images, but camera {camera!r} captured "
            f"{image_size[0]}x{image_size[1]}; use intrinsics of this resolution"
        )
    if mode == "fixed":
        return replace(k, mode="fixed")
    if sigma_px is not None or sigma_dist is not None:
        if sigma_px is None or sigma_dist is None or sigma_px <= 0 or sigma_dist <= 0:
            raise CalibrationFileError(
                "--intrinsics-sigma-px and --intrinsics-sigma-dist: give both, each positive"
            )
        sig = (sigma_px,) * 4 + (sigma_dist,) * len(k.dist)
        return replace(k, mode="prior", sigma=sig, sigma_from="options")
    if k.file_sigma is None or not all(np.isfinite(k.file_sigma)) or min(k.file_sigma) <= 0:
        raise CalibrationFileError(
            f"{k.source} states no uncertainty; a prior needs --intrinsics-sigma-px and --intrinsics-sigma-dist"
        )
    return replace(k, mode="prior", sigma=k.file_sigma, sigma_from="the file")
