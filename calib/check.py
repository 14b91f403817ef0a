"""Re-score a deployed calibration on a few new captures and say whether it drifted.

1. With the file's intrinsics and mounts held, only the board's pose is solved: the reprojection RMS per
   camera says whether the calibration still explains the images.
2. With the intrinsics held and each tool_T_cam free, the mount shift against the file (mm, deg, and in
   sigmas of its uncertainty) says which camera moved.
Static cameras (base_T_cam, the target on the tool) are checked the same way with the robot poses
inverted, as `calibrate run` solves them: their own target (tool_T_target) re-solved, base_T_cam freed.
A camera has drifted when its RMS exceeds `max(rms_factor x calibrated RMS, calibrated RMS + rms_margin_px)`
or its mount shifted by more than `max_shift_mm` / `max_rot_deg` at more than 3 sigma.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from typing import Any

import cv2
import numpy as np

from insertkit.calib.captureset import CaptureSet, load_capture_set
from insertkit.calib.detect import MIN_CORNERS, detect_capture_set
from insertkit.calib.errors import ImageSizeMismatchError, TooFewViewsError
from insertkit.calib.handeye import mean_pose, pose_error
from insertkit.calib.io import Calibration
from insertkit.calib.projection import cal_vector
from insertkit.calib.refine import CameraProblem, ImageResidual, solve_board_and_mounts
from insertkit.transforms import inv, make_T, so3_log


@dataclass
class CameraCheck:
    camera: str
    views: int
    rms_px: float
    calibrated_rms_px: float | None
    rms_limit_px: float
    shift_mm: float
    shift_deg: float
    shift_sigmas: float  # Mahalanobis distance of the mount shift
    drifted: bool
    reasons: list[str] = field(default_factory=list)


@dataclass
class CheckResult:
    capture: str
    cameras: dict[str, CameraCheck]
    skipped: list[dict[str, str]]
    not_checked: list[str]  # calibrated cameras whose new images gave no usable board view
    uncalibrated: list[str] = field(default_factory=list)  # captured cameras the calibration lacks

    @property
    def drifted(self) -> bool:
        return any(c.drifted for c in self.cameras.values())

    @property
    def complete(self) -> bool:
        """Every camera of the calibration and of the capture was checked: a check that skipped one
        cannot vouch for it."""
        return not self.not_checked and not self.uncalibrated

    @property
    def verdict(self) -> str:
        if self.drifted:
            return "DRIFTED"
        return "ok" if self.complete else "INCOMPLETE"

    def to_json(self) -> dict[str, Any]:
        return {
            "capture": self.capture,
            "verdict": self.verdict,
            "drifted": self.drifted,
            "complete": self.complete,
            "cameras": {n: c.__dict__ for n, c in self.cameras.items()},
            "skipped": self.skipped,
            "not_checked": self.not_checked,
            "uncalibrated": self.uncalibrated,
        }


def check_calibration(
    cal: Calibration,
    capture: str | os.PathLike[str] | CaptureSet,
    min_views: int = 3,
    min_corners: int = MIN_CORNERS,
    rms_factor: float = 2.0,
    rms_margin_px: float = 0.1,
    max_shift_mm: float = 0.3,
    max_rot_deg: float = 0.1,
) -> CheckResult:
    cs = capture if isinstance(capture, CaptureSet) else load_capture_set(capture)
    cams = [c for c in cs.cameras if c in cal.cameras]
    if not cams:
        raise TooFewViewsError(
            f"{cs.root}: none of its cameras {list(cs.cameras)} is in the calibration ({sorted(cal.cameras)})"
        )
    for c in cams:
        m = cal.cameras[c]
        if (m.width, m.height) != cs.image_sizes[c]:
            w, h = cs.image_sizes[c]
            raise ImageSizeMismatchError(
                f"camera {c!r}: the calibration is for {m.width}x{m.height} images but {cs.root} has {w}x{h}; "
                "check with captures at the calibrated resolution"
            )
    dets = detect_capture_set(cs, min_corners, tuple(cams))
    # static cameras see the wrist chain with the robot poses inverted (pipeline.py): their mount slot holds
    # base_T_cam and the re-solved target is tool_T_target; wrist and static cameras each have their own
    poses = {
        "tool": {v.id: v.base_T_tcp for v in cs.views},
        "base": {v.id: inv(v.base_T_tcp) for v in cs.views},
    }
    groups: dict[str, tuple[list[CameraProblem], list[np.ndarray]]] = {}
    for c in cams:
        ds = dets.by_camera[c]
        if not ds:
            continue
        m = cal.cameras[c]
        sigma = cal.sigma_px.get(c, 0.3)
        problems, guesses = groups.setdefault(m.mount, ([], []))
        problems.append(
            CameraProblem(
                c,
                (m.width, m.height),
                ds,
                cal_vector(m.fx, m.fy, m.cx, m.cy, m.dist),
                m.tool_T_cam,
                sigma,
            )
        )
        for d in ds:  # target guesses from a PnP per image with the file's model
            ok, rv, tv = cv2.solvePnP(d.object_points, d.image_points, m.K, np.asarray(m.dist, dtype=float))
            if ok:
                guesses.append(
                    poses[m.mount][d.view_id] @ m.tool_T_cam @ make_T(cv2.Rodrigues(rv)[0], np.ravel(tv))
                )
    out = {}
    for mount, (problems, guesses) in (groups or {"tool": ([], [])}).items():
        n_views = len({d.view_id for p in problems for d in p.detections})
        if n_views < min_views:
            skipped_desc = ", ".join(f"{s.camera}/{s.view_id} ({s.reason})" for s in dets.skipped) or "none"
            which = f" of {', '.join(p.name for p in problems)}" if problems else ""
            raise TooFewViewsError(
                f"{cs.root}: the board was found in {n_views} capture(s){which}, need at least {min_views}; "
                f"skipped: {skipped_desc}"
            )
        B0 = mean_pose(guesses)
        B, _, _, res_fixed = solve_board_and_mounts(problems, poses[mount], B0, free_mounts=False)
        _, mounts, covs, _ = solve_board_and_mounts(problems, poses[mount], B, free_mounts=True)
        limits = (rms_factor, rms_margin_px, max_shift_mm, max_rot_deg)
        for p in problems:
            out[p.name] = _score(p, cal, res_fixed, mounts[p.name], covs[p.name], *limits)
    skipped = [{"camera": s.camera, "view": s.view_id, "reason": s.reason} for s in dets.skipped]
    not_checked = [c for c in cal.cameras if c not in out]
    uncalibrated = [c for c in cs.cameras if c not in cal.cameras]
    return CheckResult(str(cs.root), out, skipped, not_checked, uncalibrated)


def _score(
    p: CameraProblem,
    cal: Calibration,
    res_fixed: list[ImageResidual],
    mount: np.ndarray,
    cov_new: np.ndarray,
    rms_factor: float,
    rms_margin_px: float,
    max_shift_mm: float,
    max_rot_deg: float,
) -> CameraCheck:
    """One camera's verdict: the RMS with everything held against its limit, and the freed mount's shift."""
    c = p.name
    r = np.concatenate([x.residual for x in res_fixed if x.camera == c])
    rms = float(np.sqrt((r**2).sum(1).mean()))
    cal_rms = cal.rms_px.get(c)
    limit = max(rms_factor * cal_rms, cal_rms + rms_margin_px) if cal_rms is not None else 1.0
    mm, deg = pose_error(mount, p.tool_T_cam)
    d = inv(p.tool_T_cam) @ mount
    xi = np.r_[so3_log(d[:3, :3]), d[:3, 3]]
    cov = cov_new + (cal.covariances[c].tool_T_cam if c in cal.covariances else 0.0)
    try:
        maha = float(np.sqrt(xi @ np.linalg.solve(cov, xi)))
    except np.linalg.LinAlgError:
        maha = float("nan")
    reasons = []
    if rms > limit:
        reasons.append(
            f"RMS {rms:.3f} px > limit {limit:.3f} px (calibrated {cal_rms if cal_rms is not None else float('nan'):.3f})"
        )
    if (mm > max_shift_mm or deg > max_rot_deg) and maha > 3:
        name = cal.cameras[c].mount_pose_name
        reasons.append(f"mount ({name}) moved {mm:.3f} mm / {deg:.4f} deg ({maha:.1f} sigma)")
    return CameraCheck(c, len(p.detections), rms, cal_rms, limit, mm, deg, maha, bool(reasons), reasons)


def check_text(res: CheckResult) -> str:
    lines = [
        f"check of {res.capture}",
        f"{'camera':<8} {'views':>5} {'RMS px':>7} {'limit':>7} {'shift mm':>9} {'deg':>7} {'sigmas':>7}  verdict",
    ]
    for n, c in res.cameras.items():
        lines.append(
            f"{n:<8} {c.views:>5} {c.rms_px:>7.3f} {c.rms_limit_px:>7.3f} {c.shift_mm:>9.3f} {c.shift_deg:>7.4f} "
            f"{c.shift_sigmas:>7.1f}  {'DRIFTED: ' + '; '.join(c.reasons) if c.drifted else 'ok'}"
        )
    for n in res.not_checked:
        lines.append(f"{n:<8} not checked: the board was not found in its images")
    for n in res.uncalibrated:
        lines.append(f"{n:<8} not checked: the calibration has no camera {n!r}")
    if res.skipped:
        lines.append(
            "skipped: " + ", ".join(f"{s['camera']}/{s['view']} ({s['reason']})" for s in res.skipped)
        )
    lines.append("verdict: " + res.verdict)
    return "\n".join(lines) + "\n"
