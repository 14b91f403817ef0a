"""Projection uncertainty at the working range: how far (px, and mm across the ray) the projection of a
point fixed in the tool frame may move given the calibration's covariance of intrinsics and tool_T_cam.
This is what a tracker triangulating from known robot poses inherits from the calibration."""

from __future__ import annotations

import cv2
import numpy as np

from insertkit.calib.camera import CameraModel
from insertkit.calib.io import CameraCovariance
from insertkit.calib.projection import cal_vector, project_chain

RANGES_M = (0.10, 0.20, 0.30)


def projection_uncertainty(
    cam: CameraModel,
    cov: CameraCovariance,
    ranges_m: tuple[float, ...] = RANGES_M,
    grid: tuple[int, int] = (9, 7),
) -> dict[str, dict[str, float]]:
    """Per range: median and max over an image grid of the 1-sigma worst-axis pixel error, and that
    error in mm across the ray at that range."""
    us = np.linspace(0.05, 0.95, grid[0]) * (cam.width - 1)
    vs = np.linspace(0.05, 0.95, grid[1]) * (cam.height - 1)
    uv = np.array([(u, v) for v in vs for u in us], dtype=np.float64)
    rays = cv2.undistortPoints(uv.reshape(-1, 1, 2), cam.K, np.asarray(cam.dist, dtype=float)).reshape(-1, 2)
    C = np.insert(np.insert(cov.matrix, 2, 0.0, axis=0), 2, 0.0, axis=1)  # the skew back in (cal + 6)
    cal = cal_vector(cam.fx, cam.fy, cam.cx, cam.cy, cam.dist)
    out = {}
    for r in ranges_m:
        pc = np.column_stack([rays * r, np.full(len(rays), r)])
        pt = pc @ cam.tool_T_cam[:3, :3].T + cam.tool_T_cam[:3, 3]  # fixed in the tool frame
        cp = project_chain(cal, cam.tool_T_cam, np.eye(4), np.eye(4), pt, jacobians=True)
        J = np.concatenate([cp.d_cal, cp.d_tool_T_cam], axis=2)  # (N, 2, len(cal) + 6)
        S = J @ C @ np.transpose(J, (0, 2, 1))
        sig = np.sqrt(np.maximum(np.linalg.eigvalsh(S)[:, -1], 0.0))
        f = 0.5 * (cam.fx + cam.fy)
        out[f"{r * 100:.0f}cm"] = {
            "range_m": r,
            "median_px": float(np.median(sig)),
            "max_px": float(sig.max()),
            "median_mm": float(np.median(sig) * r / f * 1000),
            "max_mm": float(sig.max() * r / f * 1000),
        }
    return out
