"""Sanity gates on a finished calibration: results no working camera has (reprojection RMS too high,
principal point outside the image, focal length implausible for the image, single views far worse than
the rest, as two captures with swapped robot poses give) refuse the write unless forced.

Swapped poses show as views whose chain residual is many times the median view's while their own PnP
fit is fine: the image is good, the robot pose attached to it is not.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from insertkit.calib.pipeline import CalibrationRun


@dataclass(frozen=True)
class GateLimits:
    max_rms_px: float = 3.0  # whole-camera reprojection RMS
    # focal length in units of the image diagonal: 0.2 is a ~136 deg diagonal FOV, 10 a ~6 deg one
    focal_min_diag: float = 0.2
    focal_max_diag: float = 10.0
    max_aspect: float = 1.1  # fx / fy (square-ish pixels)
    outlier_factor: float = 5.0  # a view's RMS above this times the median view's (and above 1 px)
    outlier_floor_px: float = 1.0


@dataclass(frozen=True)
class GateFailure:
    camera: str
    gate: str
    message: str


def check_gates(run: CalibrationRun, limits: GateLimits | None = None) -> list[GateFailure]:
    """Every failed gate, one entry each (empty when the calibration is plausible)."""
    lim = limits or GateLimits()
    out: list[GateFailure] = []
    for name, cam in run.calibration.cameras.items():
        rms = run.calibration.rms_px[name]
        if not rms <= lim.max_rms_px:
            out.append(
                GateFailure(name, "rms", f"{name}: reprojection RMS {rms:.2f} px > {lim.max_rms_px} px")
            )
        if not (0 <= cam.cx <= cam.width - 1 and 0 <= cam.cy <= cam.height - 1):
            out.append(
                GateFailure(
                    name,
                    "principal_point",
                    f"{name}: principal point ({cam.cx:.1f}, {cam.cy:.1f}) px is outside the "
                    f"{cam.width}x{cam.height} image",
                )
            )
        diag = float(np.hypot(cam.width, cam.height))
        lo, hi = lim.focal_min_diag * diag, lim.focal_max_diag * diag
        ratio = cam.fx / cam.fy if cam.fy > 0 else float("inf")
        if (
            not (lo <= cam.fx <= hi and lo <= cam.fy <= hi)
            or not 1 / lim.max_aspect <= ratio <= lim.max_aspect
        ):
            out.append(
                GateFailure(
                    name,
                    "focal",
                    f"{name}: focal fx {cam.fx:.1f} / fy {cam.fy:.1f} px is implausible for a "
                    f"{cam.width}x{cam.height} image (expected {lo:.0f}-{hi:.0f} px, fx/fy within "
                    f"{lim.max_aspect})",
                )
            )
        views = {r.view_id: r.rms_px for r in run.refined.residuals if r.camera == name}
        if len(views) >= 3:
            med = float(np.median(list(views.values())))
            thr = max(lim.outlier_factor * med, lim.outlier_floor_px)
            bad = sorted((v for v, r in views.items() if r > thr), key=lambda v: -views[v])
            if bad:
                shown = ", ".join(f"{v} ({views[v]:.1f} px)" for v in bad)
                hint = " (two views: their robot poses may be swapped)" if len(bad) == 2 else ""
                out.append(
                    GateFailure(
                        name,
                        "outlier_views",
                        f"{name}: view(s) {shown} far above the median view's {med:.2f} px{hint}; check "
                        "their robot poses",
                    )
                )
    return out
