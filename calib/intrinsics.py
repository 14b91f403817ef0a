"""Per-camera intrinsics with OpenCV (plumb_bob k1 k2 p1 p2 by default, CALIB_FIX_K3: the model GTSAM's
Cal3DS2 uses; or + k3, or the rational model), with iterative outlier rejection of corners and of views. It also gives each view's cam_T_target, which the
hand-eye seeds need."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import cv2
import numpy as np
from numpy.typing import NDArray

from insertkit.calib.camera import DISTORTION_TERMS
from insertkit.calib.detect import Detection
from insertkit.calib.errors import TooFewViewsError
from insertkit.transforms import Mat4, make_T

RAYLEIGH_MEDIAN = float(np.sqrt(2 * np.log(2)))  # median of |r| / sigma for 2-D Gaussian residuals
# cv2.calibrateCamera flags of each distortion model (camera.DISTORTION_TERMS)
MODEL_FLAGS = {"plumb_bob": cv2.CALIB_FIX_K3, "k3": 0, "rational": cv2.CALIB_RATIONAL_MODEL}


@dataclass
class IntrinsicsResult:
    camera: str
    image_size: tuple[int, int]
    K: NDArray[np.float64]
    dist: NDArray[np.float64]  # the model's terms, OpenCV order (k1 k2 p1 p2 for plumb_bob)
    rms_px: float
    sigma_px: float  # robust per-axis corner noise
    detections: list[Detection]  # the views kept, corners restricted to inliers
    cam_T_target: dict[str, Mat4]
    rejected_views: dict[str, str] = field(default_factory=dict)  # view id -> reason
    rejected_corners: int = 0


def robust_sigma(norms: NDArray[np.float64]) -> float:
    """Per-axis sigma of 2-D residuals from the median of their norms (robust to outliers)."""
    return float(np.median(norms) / RAYLEIGH_MEDIAN) if len(norms) else float("nan")


def _residuals(
    dets: list[Detection],
    K: NDArray[np.float64],
    dist: NDArray[np.float64],
    rvecs: Sequence[NDArray[np.float64]],
    tvecs: Sequence[NDArray[np.float64]],
):
    out = []
    for d, rv, tv in zip(dets, rvecs, tvecs, strict=True):
        uv, _ = cv2.projectPoints(d.object_points, rv, tv, K, dist)
        out.append(np.linalg.norm(uv.reshape(-1, 2) - d.image_points, axis=1))
    return out


def calibrate_intrinsics(
    camera: str,
    detections: list[Detection],
    image_size: tuple[int, int],
    min_views: int = 8,
    reject_sigma: float = 4.0,
    min_threshold_px: float = 0.1,
    rounds: int = 4,
    known: tuple[NDArray[np.float64], NDArray[np.float64]] | None = None,
    model: str = "plumb_bob",
) -> IntrinsicsResult:
    """OpenCV calibrateCamera with the distortion `model`'s terms, then drop corners beyond `reject_sigma` robust sigmas (and views
    left with too few corners) and recalibrate until nothing changes. With `known` (K, k1 k2 p1 p2) the
    intrinsics are not estimated: each view's pose comes from solvePnP with them (and their model)."""
    if model not in MODEL_FLAGS:
        raise ValueError(f"distortion model {model!r}; use one of {list(MODEL_FLAGS)}")
    dets = list(detections)
    rejected_views: dict[str, str] = {}
    n_rejected = 0
    _require(camera, dets, min_views, rejected_views)
    criteria = (cv2.TERM_CRITERIA_COUNT + cv2.TERM_CRITERIA_EPS, 100, 1e-12)
    for _ in range(rounds):
        obj = [d.object_points.astype(np.float32) for d in dets]
        img = [d.image_points.astype(np.float32) for d in dets]
        rms, K, dist, rvecs, tvecs = _fit(obj, img, image_size, criteria, known, model)
        res = _residuals(dets, K, dist, rvecs, tvecs)
        sigma = robust_sigma(np.concatenate(res))
        thr = max(reject_sigma * sigma, min_threshold_px)
        changed = False
        kept = []
        for d, r in zip(dets, res, strict=True):
            good = r <= thr
            if good.all():
                kept.append(d)
                continue
            changed = True
            n_rejected += int((~good).sum())
            if good.sum() < max(6, len(good) // 2):
                rejected_views[d.view_id] = f"{(~good).sum()} of {len(good)} corners beyond {thr:.2f} px"
                continue
            kept.append(
                Detection(d.camera, d.view_id, d.ids[good], d.image_points[good], d.object_points[good])
            )
        dets = kept
        _require(camera, dets, min_views, rejected_views)
        if not changed:
            break
    else:
        obj = [d.object_points.astype(np.float32) for d in dets]
        img = [d.image_points.astype(np.float32) for d in dets]
        rms, K, dist, rvecs, tvecs = _fit(obj, img, image_size, criteria, known, model)
        sigma = robust_sigma(np.concatenate(_residuals(dets, K, dist, rvecs, tvecs)))
    n_dist = len(known[1]) if known is not None else len(DISTORTION_TERMS[model])
    dist = np.asarray(dist, dtype=float).ravel()[:n_dist]
    cam_T_target = {
        d.view_id: make_T(cv2.Rodrigues(rv)[0], np.ravel(tv))
        for d, rv, tv in zip(dets, rvecs, tvecs, strict=True)
    }
    return IntrinsicsResult(
        camera,
        image_size,
        np.asarray(K, dtype=float),
        dist.copy(),
        float(rms),
        sigma,
        dets,
        cam_T_target,
        rejected_views,
        n_rejected,
    )


def _fit(
    obj: list[NDArray[np.float32]],
    img: list[NDArray[np.float32]],
    image_size: tuple[int, int],
    criteria: tuple[int, int, float],
    known: tuple[NDArray[np.float64], NDArray[np.float64]] | None,
    model: str,
):
    if known is None:
        flags = MODEL_FLAGS[model]
        return cv2.calibrateCamera(obj, img, image_size, None, None, flags=flags, criteria=criteria)
    K, dist = np.asarray(known[0], dtype=float), np.asarray(known[1], dtype=float).ravel()
    rvecs, tvecs, sq, n = [], [], 0.0, 0
    for o, i in zip(obj, img, strict=True):
        # IPPE for planar targets, then LM polish with all points
        ok, rv, tv = cv2.solvePnP(o, i, K, dist, flags=cv2.SOLVEPNP_IPPE)
        if not ok:
            ok, rv, tv = cv2.solvePnP(o, i, K, dist, flags=cv2.SOLVEPNP_ITERATIVE)
        rv, tv = cv2.solvePnPRefineLM(o, i, K, dist, rv, tv)
        uv, _ = cv2.projectPoints(o, rv, tv, K, dist)
        sq += float(((uv.reshape(-1, 2) - i.reshape(-1, 2)) ** 2).sum())
        n += len(o)
        rvecs.append(rv)
        tvecs.append(tv)
    return float(np.sqrt(sq / max(n, 1))), K, dist, rvecs, tvecs


def _require(camera: str, dets: list[Detection], min_views: int, rejected: dict[str, str]) -> None:
    if len(dets) < min_views:
        extra = f"; views dropped as outliers: {', '.join(sorted(rejected))}" if rejected else ""
        raise TooFewViewsError(
            f"camera {camera!r}: {len(dets)} usable view(s), need at least {min_views}{extra}; "
            "capture more views with the board in this camera's image (or lower --min-views)"
        )
