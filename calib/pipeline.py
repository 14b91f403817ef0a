"""The whole calibration of a capture set: detection -> per-camera intrinsics -> OpenCV hand-eye seeds ->
joint GTSAM refinement -> camera models with covariances. `calibrate run` and the benchmark call this."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from insertkit.calib.camera import CameraModel
from insertkit.calib.captureset import CaptureSet, load_capture_set
from insertkit.calib.detect import MIN_CORNERS, Detections, detect_capture_set
from insertkit.calib.errors import CaptureSetError, DegenerateDataError, TooFewViewsError
from insertkit.calib.handeye import Seed, best_seed, mean_pose, opencv_seeds
from insertkit.calib.intrinsics import IntrinsicsResult, calibrate_intrinsics
from insertkit.calib.io import Calibration, CameraCovariance
from insertkit.calib.projection import cal9_from_model
from insertkit.calib.refine import CameraProblem, RefineResult, refine
from insertkit.transforms import Mat4

MIN_VIEWS = 8


@dataclass
class CalibrationRun:
    capture: CaptureSet
    detections: Detections
    intrinsics: dict[str, IntrinsicsResult]
    seeds: dict[str, list[Seed]]
    refined: RefineResult
    calibration: Calibration


def _models(res: RefineResult, sizes: dict[str, tuple[int, int]]) -> dict[str, CameraModel]:
    out = {}
    for c, cal in res.cal9.items():
        fx, fy, _, cx, cy, k1, k2, p1, p2 = (float(v) for v in cal)
        w, h = sizes[c]
        out[c] = CameraModel(c, w, h, fx, fy, cx, cy, (k1, k2, p1, p2), res.tool_T_cam[c].copy())
    return out


def _drop_skew(cov15: np.ndarray) -> np.ndarray:
    keep = [0, 1, 3, 4, 5, 6, 7, 8, *range(9, 15)]
    return cov15[np.ix_(keep, keep)]


def run_calibration(
    capture: str | CaptureSet,
    cameras: tuple[str, ...] | None = None,
    min_views: int = MIN_VIEWS,
    min_corners: int = MIN_CORNERS,
    progress: Callable[[int], None] | None = None,
) -> CalibrationRun:
    cs = capture if isinstance(capture, CaptureSet) else load_capture_set(capture)
    cams = tuple(cameras) if cameras else cs.cameras
    unknown = [c for c in cams if c not in cs.cameras]
    if unknown:
        raise CaptureSetError(f"camera(s) {unknown} are not in {cs.root}; cameras there: {list(cs.cameras)}")
    if len(cs.views) < min_views:
        raise TooFewViewsError(
            f"{cs.root}: {len(cs.views)} capture(s) in poses.yaml, need at least {min_views} per camera"
        )
    dets = detect_capture_set(cs, min_corners, cams, progress)
    for c in cams:
        if dets.count(c) < min_views:
            skipped = [f"{s.view_id} ({s.reason})" for s in dets.skipped if s.camera == c]
            raise TooFewViewsError(
                f"camera {c!r}: board found in {dets.count(c)} of {len(cs.views)} views, need at least "
                f"{min_views}; skipped: {', '.join(skipped) or 'none'}. Capture more views with the whole "
                "board in this camera's image"
            )
    base_T_tcp = {v.id: v.base_T_tcp for v in cs.views}
    intr = {c: calibrate_intrinsics(c, dets.by_camera[c], cs.image_sizes[c], min_views) for c in cams}
    seeds, problems, board_guesses = {}, [], []
    for c in cams:
        r = intr[c]
        seeds[c] = opencv_seeds(r.K, r.dist, r.cam_T_target, base_T_tcp, r.detections)
        try:
            best = best_seed(seeds[c])
        except ValueError:
            raise DegenerateDataError(
                f"camera {c!r}: every OpenCV hand-eye method failed; the robot poses need more rotation "
                "(tilts of 20-45 deg about different axes)"
            ) from None
        board_guesses.append((best.rms_px, best.base_T_target))
        problems.append(
            CameraProblem(
                c,
                cs.image_sizes[c],
                r.detections,
                cal9_from_model(r.K[0, 0], r.K[1, 1], r.K[0, 2], r.K[1, 2], r.dist),
                best.tool_T_cam,
                r.sigma_px,
            )
        )
    base_T_target0: Mat4 = mean_pose([B for _, B in board_guesses])
    res = refine(problems, base_T_tcp, base_T_target0)
    models = _models(res, cs.image_sizes)
    cov = {c: CameraCovariance(_drop_skew(res.covariance[c])) for c in cams}
    calib = Calibration(
        cameras=models,
        covariances=cov,
        base_T_target=res.base_T_target,
        base_T_target_cov=res.base_T_target_cov,
        sigma_px=dict(res.sigma_px),
        rms_px={c: _rms(res, c) for c in cams},
        info={"capture": str(cs.root), "views": len(cs.views), "target": cs.target.to_dict()},
    )
    return CalibrationRun(cs, dets, intr, seeds, res, calib)


def _rms(res: RefineResult, camera: str) -> float:
    r = np.concatenate([x.residual for x in res.residuals if x.camera == camera])
    return float(np.sqrt((r**2).sum(1).mean()))
