"""Multi-view geometry the tracker needs: rays, back-projection onto known heights, triangulation
(``gtsam.triangulatePoint3`` over a ``CameraSetCal3DS2``), and small rigid fits."""

from __future__ import annotations

from collections.abc import Sequence

import gtsam
import numpy as np
from numpy.typing import NDArray

from insertkit.calib.camera import CameraModel
from insertkit.transforms import Mat4


def cal3ds2(cam: CameraModel) -> gtsam.Cal3DS2:
    k1, k2, p1, p2 = cam.dist
    return gtsam.Cal3DS2(cam.fx, cam.fy, 0.0, cam.cx, cam.cy, k1, k2, p1, p2)


def undistort_normalized(cam: CameraModel, uv: NDArray[np.float64], iters: int = 8) -> NDArray[np.float64]:
    """Normalized image coordinates (x/z, y/z) of pixels, inverting k1 k2 p1 p2 by fixed-point iteration."""
    uv = np.asarray(uv, dtype=float).reshape(-1, 2)
    xd = (uv[:, 0] - cam.cx) / cam.fx
    yd = (uv[:, 1] - cam.cy) / cam.fy
    k1, k2, p1, p2 = cam.dist
    if not any(cam.dist):
        return np.column_stack([xd, yd])
    x, y = xd.copy(), yd.copy()
    for _ in range(iters):
        r2 = x * x + y * y
        radial = 1 + k1 * r2 + k2 * r2 * r2
        dx = 2 * p1 * x * y + p2 * (r2 + 2 * x * x)
        dy = p1 * (r2 + 2 * y * y) + 2 * p2 * x * y
        x = (xd - dx) / radial
        y = (yd - dy) / radial
    return np.column_stack([x, y])


def world_rays(
    cam: CameraModel, world_T_cam: Mat4, uv: NDArray[np.float64]
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Origin (3,) and unit directions (N, 3) in the world of the rays through pixels ``uv``."""
    xy = undistort_normalized(cam, uv)
    d = np.column_stack([xy, np.ones(len(xy))]) @ world_T_cam[:3, :3].T
    return world_T_cam[:3, 3].copy(), d / np.linalg.norm(d, axis=1, keepdims=True)


def backproject_to_heights(
    cam: CameraModel, world_T_cam: Mat4, uv: NDArray[np.float64], heights: NDArray[np.float64]
) -> tuple[NDArray[np.float64], NDArray[np.bool_]]:
    """World points (N, 3) where the pixel rays meet horizontal planes z = ``heights`` (world), and
    whether the meeting is in front of the camera."""
    o, d = world_rays(cam, world_T_cam, uv)
    dz = d[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        s = (np.asarray(heights, float) - o[2]) / dz
    ok = np.isfinite(s) & (s > 0.05)
    p = o + s[:, None] * d
    p[~ok] = np.nan
    return p, ok


def pinhole(cam: CameraModel, world_T_cam: Mat4) -> gtsam.PinholeCameraCal3DS2:
    return gtsam.PinholeCameraCal3DS2(gtsam.Pose3(world_T_cam), cal3ds2(cam))


def triangulate(
    cams: Sequence[CameraModel],
    world_T_cams: Sequence[Mat4],
    uvs: Sequence[NDArray[np.float64]],
    pinholes: Sequence[gtsam.PinholeCameraCal3DS2] | None = None,
) -> NDArray[np.float64]:
    """One world point from its pixels in two or more views (DLT, then GTSAM's nonlinear refinement).
    ``pinholes``: the same views already built (``pinhole``), when one frame triangulates many points."""
    cs = gtsam.CameraSetCal3DS2()
    meas = []
    if pinholes is None:
        pinholes = [pinhole(cam, T) for cam, T in zip(cams, world_T_cams, strict=True)]
    for ph, uv in zip(pinholes, uvs, strict=True):
        cs.append(ph)
        meas.append(np.asarray(uv, float).reshape(2))
    return np.asarray(gtsam.triangulatePoint3(cs, meas, 1e-9, True), float).reshape(3)


def project_world(cam: CameraModel, cam_T_world: Mat4, world_p: NDArray[np.float64]) -> NDArray[np.float64]:
    """Pixels of world points (NaN behind the camera)."""
    pc = np.asarray(world_p, float).reshape(-1, 3) @ cam_T_world[:3, :3].T + cam_T_world[:3, 3]
    out = np.full((len(pc), 2), np.nan)
    ok = pc[:, 2] > 1e-3
    if ok.any():
        out[ok] = cam.project(pc[ok])
    return out


def rigid_2d(model: NDArray[np.float64], data: NDArray[np.float64]) -> tuple[float, NDArray[np.float64]]:
    """Least-squares (angle, translation) with data ~ R(angle) @ model + t (2-D Procrustes)."""
    mc, dc = model.mean(0), data.mean(0)
    a, b = model - mc, data - dc
    s = np.sum(a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0])
    c = np.sum(a[:, 0] * b[:, 0] + a[:, 1] * b[:, 1])
    ang = float(np.arctan2(s, c))
    R = rot2(ang)
    return ang, dc - R @ mc


def rot2(angle: float) -> NDArray[np.float64]:
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, -s], [s, c]])


def wrap_angle(a):
    return (np.asarray(a) + np.pi) % (2 * np.pi) - np.pi


__all__ = [
    "backproject_to_heights",
    "cal3ds2",
    "pinhole",
    "project_world",
    "rigid_2d",
    "rot2",
    "triangulate",
    "undistort_normalized",
    "world_rays",
    "wrap_angle",
]
