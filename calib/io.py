"""The calibration file (YAML, written atomically): what the tracker reads.

    format: insertkit-calibration/1
    cameras:
      <name>:
        model: pinhole-k1k2p1p2          # OpenCV k1 k2 p1 p2, k3 = 0: GTSAM Cal3DS2 with skew 0
                                         # (or pinhole-k1k2p1p2k3, pinhole-rational: MODELS)
        image_size: {width: W, height: H}
        fx, fy, cx, cy                   # px; OpenCV convention, pixel centres at integers
        dist: {k1, k2, p1, p2}           # + k3, or + k3 k4 k5 k6 (the model's terms)
        tool_T_cam: {xyz, quat_wxyz}     # the camera's optical frame in the TCP frame (wrist cameras)
        base_T_cam: {xyz, quat_wxyz}     # instead, for a camera fixed in the cell (setup eye_to_hand)
        rms_px, sigma_px                 # reprojection RMS and the robust per-axis corner noise
        covariance: {order: [fx, fy, cx, cy, <dist terms>, rx, ry, rz, x, y, z], matrix: 14x14 (15, 18)}
    base_T_target: {xyz, quat_wxyz}      # where the board was (robot base frame; wrist cameras)
    base_T_target_covariance: {order: [rx, ry, rz, x, y, z], matrix: 6x6}
    tool_T_target, tool_T_target_covariance   # the board on the tool (static cameras)

Pose covariances are GTSAM's: tangent [rotation (rad); translation (m)] in the pose's own (body) frame,
i.e. tool_T_cam's is in the camera frame. docs/calibrate.md describes every field.
"""

from __future__ import annotations

import datetime as _dt
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import yaml
from numpy.typing import NDArray

from insertkit.atomic import atomic_write_text
from insertkit.bounded_yaml import load_file
from insertkit.calib.camera import DISTORTION_TERMS, CameraModel
from insertkit.calib.errors import CalibrationError, CalibrationFileError, ImageSizeMismatchError
from insertkit.errors import one_line
from insertkit.transforms import Mat4, pose_from_dict, pose_to_dict

FORMAT = "insertkit-calibration/1"
# the file's model name of each distortion model (plumb_bob keeps the name files had before k3/rational)
MODELS = {"plumb_bob": "pinhole-k1k2p1p2", "k3": "pinhole-k1k2p1p2k3", "rational": "pinhole-rational"}
MODEL = MODELS["plumb_bob"]
POSE_ORDER = ("rx", "ry", "rz", "x", "y", "z")


def cov_order(model: str = "plumb_bob") -> tuple[str, ...]:
    """The covariance's row names for a camera of this distortion model."""
    return ("fx", "fy", "cx", "cy", *DISTORTION_TERMS[model], *POSE_ORDER)


COV_ORDER = cov_order()


@dataclass(frozen=True)
class CameraCovariance:
    """Joint covariance of one camera's intrinsics and tool_T_cam (order `cov_order(model)`: 14x14 for
    plumb_bob, 15x15 with k3, 18x18 rational)."""

    matrix: NDArray[np.float64]

    @property
    def order(self) -> tuple[str, ...]:
        n = len(self.matrix) - 10  # fx fy cx cy and the pose's 6 around the distortion terms
        model = next((m for m, t in DISTORTION_TERMS.items() if len(t) == n), None)
        if model is None:
            raise ValueError(f"a {len(self.matrix)}x{len(self.matrix)} camera covariance fits no model")
        return cov_order(model)

    @property
    def intrinsics(self) -> NDArray[np.float64]:
        """Over fx, fy, cx, cy (px) and the distortion terms."""
        return self.matrix[:-6, :-6]

    @property
    def tool_T_cam(self) -> NDArray[np.float64]:
        """6x6 over [rotation (rad); translation (m)] of tool_T_cam, in the camera frame."""
        return self.matrix[-6:, -6:]

    def sigmas(self) -> dict[str, float]:
        return {k: float(np.sqrt(max(v, 0.0))) for k, v in zip(self.order, np.diag(self.matrix), strict=True)}


@dataclass
class Calibration:
    cameras: dict[str, CameraModel]
    covariances: dict[str, CameraCovariance]
    base_T_target: Mat4 | None = None
    base_T_target_cov: NDArray[np.float64] | None = None
    sigma_px: dict[str, float] = field(default_factory=dict)
    rms_px: dict[str, float] = field(default_factory=dict)
    info: dict[str, Any] = field(default_factory=dict)
    tool_T_target: Mat4 | None = None  # the board on the tool, when static cameras were calibrated
    tool_T_target_cov: NDArray[np.float64] | None = None


def _matrix(m: NDArray[np.float64]) -> list[list[float]]:
    return [[float(f"{v:.10g}") for v in row] for row in np.asarray(m, dtype=float)]


def _target_pose_to_dict(key: str, pose: Mat4 | None, cov: NDArray[np.float64] | None) -> dict[str, Any]:
    """A target's pose (`base_T_target`: the board fixed in the cell; `tool_T_target`: on the tool) and
    its covariance, under `key` and `key`_covariance; what is None is left out."""
    out: dict[str, Any] = {}
    if pose is not None:
        out[key] = pose_to_dict(pose)
    if cov is not None:
        out[f"{key}_covariance"] = {"order": list(POSE_ORDER), "matrix": _matrix(cov)}
    return out


def calibration_to_dict(cal: Calibration) -> dict[str, Any]:
    cams = {}
    for name, c in cal.cameras.items():
        entry: dict[str, Any] = {
            "model": MODELS[c.distortion_model],
            "image_size": {"width": int(c.width), "height": int(c.height)},
            "fx": float(c.fx),
            "fy": float(c.fy),
            "cx": float(c.cx),
            "cy": float(c.cy),
            "dist": dict(zip(DISTORTION_TERMS[c.distortion_model], (float(v) for v in c.dist), strict=True)),
            c.mount_pose_name: pose_to_dict(c.tool_T_cam),
        }
        if name in cal.rms_px:
            entry["rms_px"] = float(cal.rms_px[name])
        if name in cal.sigma_px:
            entry["sigma_px"] = float(cal.sigma_px[name])
        if name in cal.covariances:
            cov = cal.covariances[name]
            entry["covariance"] = {"order": list(cov.order), "matrix": _matrix(cov.matrix)}
        cams[name] = entry
    out: dict[str, Any] = {
        "format": FORMAT,
        "created_utc": _dt.datetime.now(_dt.timezone.utc).strftime("%Y-%m-%dT%H:%M:%SZ"),
        "cameras": cams,
    }
    out.update(_target_pose_to_dict("base_T_target", cal.base_T_target, cal.base_T_target_cov))
    out.update(_target_pose_to_dict("tool_T_target", cal.tool_T_target, cal.tool_T_target_cov))
    if cal.info:
        out["info"] = cal.info
    return out


def save_calibration(path: str | os.PathLike[str], cal: Calibration) -> Path:
    """Write the calibration YAML atomically (a temporary file renamed over `path`)."""
    text = "# insertkit camera calibration; fields: docs/calibrate.md\n" + yaml.safe_dump(
        calibration_to_dict(cal), sort_keys=False, default_flow_style=None, width=200
    )
    return atomic_write_text(path, text)


def _get(d: dict, key: str, where: str, typ: type[float] | None = None):
    if not isinstance(d, dict) or key not in d:
        raise CalibrationFileError(f"{where}.{key} is missing")
    v = d[key]
    if typ is float:
        try:
            v = float(v)
        except (TypeError, ValueError):
            raise CalibrationFileError(f"{where}.{key}: {v!r} is not a number") from None
        if not np.isfinite(v):
            raise CalibrationFileError(f"{where}.{key}: {v!r} is not finite")
    return v


def _square(m: Any, n: int, where: str) -> NDArray[np.float64]:
    try:
        a = np.asarray(m, dtype=float)
    except (TypeError, ValueError):
        raise CalibrationFileError(f"{where}: not a numeric matrix") from None
    if a.shape != (n, n) or not np.isfinite(a).all():
        raise CalibrationFileError(f"{where}: expected a finite {n}x{n} matrix, got shape {a.shape}")
    return a


def _pose(d: Any, where: str) -> Mat4:
    try:
        xyz, q = np.asarray(d["xyz"], dtype=float), np.asarray(d["quat_wxyz"], dtype=float)
    except (TypeError, KeyError, ValueError):
        raise CalibrationFileError(f"{where}: expected {{xyz: [x, y, z], quat_wxyz: [w, x, y, z]}}") from None
    if xyz.shape != (3,) or q.shape != (4,) or abs(np.linalg.norm(q) - 1) > 1e-3:
        raise CalibrationFileError(f"{where}: xyz needs 3 numbers and quat_wxyz a unit quaternion")
    return pose_from_dict(d)


def load_calibration(
    path: str | os.PathLike[str],
    expect_size: tuple[int, int] | dict[str, tuple[int, int]] | None = None,
) -> Calibration:
    """Read a calibration YAML. `expect_size` ((width, height) for every camera, or per camera name)
    is checked against each camera's image size: a file made for another resolution raises
    ImageSizeMismatchError instead of silently projecting to the wrong pixels. Any malformed value is a
    one-line CalibrationFileError."""
    try:
        return _load_calibration(Path(path), expect_size)
    except CalibrationError:
        raise
    except (TypeError, ValueError, OverflowError, AttributeError, KeyError, IndexError) as exc:
        # a value of the wrong shape or size where the checks expect another (a {} for a number, a
        # 400-digit integer)
        raise CalibrationFileError(
            f"{path}: a malformed value ({type(exc).__name__}: {one_line(exc, 240)})"
        ) from None


def _load_calibration(
    path: Path, expect_size: tuple[int, int] | dict[str, tuple[int, int]] | None
) -> Calibration:
    if not path.is_file():
        raise CalibrationFileError(
            f"{path}: no such calibration file; make one with `insertkit calibrate run`"
        )
    d = load_file(path, CalibrationFileError)
    if not isinstance(d, dict) or d.get("format") != FORMAT:
        got = d.get("format") if isinstance(d, dict) else None
        raise CalibrationFileError(f"{path}: format {got!r}; expected {FORMAT!r}")
    cams_d = _get(d, "cameras", str(path.name))
    if not isinstance(cams_d, dict) or not cams_d:
        raise CalibrationFileError(f"{path}: cameras must map camera names to their calibration")
    cameras, covs, rms, sig = {}, {}, {}, {}
    for name, c in cams_d.items():
        w = f"cameras.{name}"
        model = next((m for m, n in MODELS.items() if n == _get(c, "model", w)), None)
        if model is None:
            raise CalibrationFileError(
                f"{path}: {w}.model {c['model']!r}; known models: {', '.join(MODELS.values())}"
            )
        size = _get(c, "image_size", w)
        try:
            width, height = int(size["width"]), int(size["height"])
        except (TypeError, KeyError, ValueError):
            raise CalibrationFileError(f"{path}: {w}.image_size must be {{width: W, height: H}}") from None
        dist = _get(c, "dist", w)
        k = tuple(_get(dist, key, f"{w}.dist", float) for key in DISTORTION_TERMS[model])
        if isinstance(c, dict) and ("tool_T_cam" in c) == ("base_T_cam" in c):
            raise CalibrationFileError(
                f"{path}: {w} needs exactly one of tool_T_cam (a wrist camera) or base_T_cam (a static one)"
            )
        mount_key = "tool_T_cam" if "tool_T_cam" in c else "base_T_cam"
        cameras[name] = CameraModel(
            str(name),
            width,
            height,
            _get(c, "fx", w, float),
            _get(c, "fy", w, float),
            _get(c, "cx", w, float),
            _get(c, "cy", w, float),
            k,
            _pose(_get(c, mount_key, w), f"{path}: {w}.{mount_key}"),
            "tool" if mount_key == "tool_T_cam" else "base",
        )
        if "covariance" in c:
            cv = c["covariance"]
            order = cov_order(model)
            if not isinstance(cv, dict) or tuple(cv.get("order", ())) != order:
                raise CalibrationFileError(f"{path}: {w}.covariance.order must be {list(order)} ({w}.model)")
            covs[name] = CameraCovariance(
                _square(cv.get("matrix"), len(order), f"{path}: {w}.covariance.matrix")
            )
        if "rms_px" in c:
            rms[name] = _get(c, "rms_px", w, float)
        if "sigma_px" in c:
            sig[name] = _get(c, "sigma_px", w, float)
    _check_size(path, cameras, expect_size)
    B, B_cov = _target_pose_of(d, "base_T_target", path)
    tool_T_target, tt_cov = _target_pose_of(d, "tool_T_target", path)
    return Calibration(cameras, covs, B, B_cov, sig, rms, d.get("info") or {}, tool_T_target, tt_cov)


def _target_pose_of(
    d: dict[str, Any], key: str, path: Path
) -> tuple[Mat4 | None, NDArray[np.float64] | None]:
    """The pose and covariance `_target_pose_to_dict` wrote under `key`, each None when absent."""
    pose = _pose(d[key], f"{path}: {key}") if key in d else None
    cov = None
    if f"{key}_covariance" in d:
        cv = d[f"{key}_covariance"]
        # A matrix in another order (x y z first, as some tools write) would load as the wrong variances.
        if not isinstance(cv, dict) or tuple(cv.get("order", ())) != POSE_ORDER:
            raise CalibrationFileError(f"{path}: {key}_covariance.order must be {list(POSE_ORDER)}")
        cov = _square(cv.get("matrix"), 6, f"{path}: {key}_covariance.matrix")
    return pose, cov


def _check_size(
    path: Path,
    cameras: dict[str, CameraModel],
    expect: tuple[int, int] | dict[str, tuple[int, int]] | None,
) -> None:
    if expect is None:
        return
    wanted = expect if isinstance(expect, dict) else dict.fromkeys(cameras, tuple(expect))
    for name, size in wanted.items():
        if name not in cameras:
            raise ImageSizeMismatchError(f"{path}: no camera {name!r}; the file has {sorted(cameras)}")
        c = cameras[name]
        w, h = (int(v) for v in size)
        if (c.width, c.height) != (w, h):
            raise ImageSizeMismatchError(
                f"{path}: camera {name!r} was calibrated for {c.width}x{c.height} images, not {w}x{h}; "
                f"use images of {c.width}x{c.height}, recalibrate at {w}x{h}, or rescale the model "
                f"explicitly with CameraModel.scaled({w / c.width:g})"
            )
