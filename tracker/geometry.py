"""Multi-view geometry the tracker needs: rays, back-projection onto known heights, triangulation
(``gtsam.triangulatePoint3`` over a ``CameraSetCal3DS2``), and small rigid fits."""

from __future__ import annotations

from collections.abc import Sequence

import gtsam
import numpy as np
from numpy.typing import ArrayLike, NDArray

from insertkit.calib.camera import CameraModel
from insertkit.tracker.errors import CalibrationMismatchError
from insertkit.transforms import Mat4, inv


def cal3ds2(cam: CameraModel) -> gtsam.Cal3DS2:
    _require_plumb_bob(cam)
    k1, k2, p1, p2 = cam.dist
    return gtsam.Cal3DS2(cam.fx, cam.fy, 0.0, cam.cx, cam.cy, k1, k2, p1, p2)


def _require_plumb_bob(cam: CameraModel) -> None:
    if cam.distortion_model != "plumb_bob":
        raise CalibrationMismatchError(
            f"camera {cam.name!r}: the tracker's geometry uses k1 k2 p1 p2 distortion only, not "
            f"{cam.distortion_model}; recalibrate with `insertkit calibrate run --distortion plumb_bob`"
        )


def undistort_normalized(cam: CameraModel, uv: NDArray[np.float64], iters: int = 8) -> NDArray[np.float64]:
    """Normalized image coordinates (x/z, y/z) of pixels, inverting k1 k2 p1 p2 by fixed-point iteration."""
    _require_plumb_bob(cam)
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


def triangulate_many(
    cams: Sequence[CameraModel],
    world_T_cams: Sequence[Mat4],
    view: NDArray[np.int64],
    uv: NDArray[np.float64],
    point: NDArray[np.int64],
    n_points: int,
    iterations: int = 2,
) -> tuple[NDArray[np.float64], NDArray[np.bool_]]:
    """Many world points at once, each from its pixels in two or more views: pixel ``uv[i]`` of point
    ``point[i]`` in view ``view[i]`` (an index into ``cams``). The least-squares point of ``triangulate``
    (DLT on the undistorted rays, then Gauss-Newton on the pixel error; two steps agree with it to 0.1 um
    under 6 px noise and 60 px outliers), for all points in a few array operations. Returns the points
    (n_points, 3) and which of them the views fix (two distinct views, rays not parallel)."""
    cam_T_worlds = [inv(T) for T in world_T_cams]
    xy = np.zeros((len(uv), 2))
    P = np.zeros((len(uv), 3, 4))  # each pixel's cam_T_world rows
    for c, cam in enumerate(cams):
        m = view == c
        xy[m] = undistort_normalized(cam, uv[m])
        P[m] = cam_T_worlds[c][:3]
    # DLT: x P3 - P1 = 0 and y P3 - P2 = 0 per pixel; the null vector of each point's stacked rows
    A = np.stack([xy[:, :1] * P[:, 2] - P[:, 0], xy[:, 1:] * P[:, 2] - P[:, 1]], axis=1)  # (N, 2, 4)
    AtA = np.zeros((n_points, 4, 4))
    np.add.at(AtA, point, np.einsum("nri,nrj->nij", A, A))
    lam, vec = np.linalg.eigh(AtA)
    h = vec[:, :, 0]
    views = np.zeros((n_points, len(cams)), bool)
    views[point, view] = True
    ok = (views.sum(1) >= 2) & (lam[:, 1] > 1e-18 * lam[:, 3]) & (np.abs(h[:, 3]) > 1e-12)
    X = np.where(ok[:, None], h[:, :3] / np.where(ok, h[:, 3], 1.0)[:, None], 0.0)
    for _ in range(iterations):
        r = np.zeros((len(uv), 2))
        J = np.zeros((len(uv), 2, 3))
        for c, cam in enumerate(cams):
            m = view == c
            r[m], J[m] = _pixels_and_jacobian(cam, cam_T_worlds[c], X[point[m]])
        r -= uv
        JtJ, Jtr = np.zeros((n_points, 3, 3)), np.zeros((n_points, 3))
        np.add.at(JtJ, point, np.einsum("nri,nrj->nij", J, J))
        np.add.at(Jtr, point, np.einsum("nri,nr->ni", J, r))
        JtJ[~ok] = np.eye(3)
        X = X - np.linalg.solve(JtJ, Jtr[..., None])[..., 0]
    return X, ok


def _pixels_and_jacobian(
    cam: CameraModel, cam_T_world: Mat4, world_p: NDArray[np.float64]
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Pixels (N, 2) of world points (N, 3) in front of the camera and d(pixel)/d(world point) (N, 2, 3)."""
    R = cam_T_world[:3, :3]
    pc = world_p @ R.T + cam_T_world[:3, 3]
    z = pc[:, 2]
    x, y = pc[:, 0] / z, pc[:, 1] / z
    _require_plumb_bob(cam)
    k1, k2, p1, p2 = cam.dist
    r2 = x * x + y * y
    radial = 1 + k1 * r2 + k2 * r2 * r2
    dradial = k1 + 2 * k2 * r2  # d radial / d r2
    D = np.empty((len(pc), 2, 2))  # d(u, v) / d(x, y)
    D[:, 0, 0] = cam.fx * (radial + 2 * x * x * dradial + 2 * p1 * y + 6 * p2 * x)
    D[:, 0, 1] = cam.fx * (2 * x * y * dradial + 2 * p1 * x + 2 * p2 * y)
    D[:, 1, 0] = cam.fy * (2 * x * y * dradial + 2 * p1 * x + 2 * p2 * y)
    D[:, 1, 1] = cam.fy * (radial + 2 * y * y * dradial + 6 * p1 * y + 2 * p2 * x)
    dxy = np.zeros((len(pc), 2, 3))  # d(x, y) / d(camera point)
    dxy[:, 0, 0] = dxy[:, 1, 1] = 1 / z
    dxy[:, 0, 2], dxy[:, 1, 2] = -x / z, -y / z
    return cam.project(pc), D @ dxy @ R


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


def wrap_angle(a: ArrayLike) -> NDArray[np.float64]:
    return (np.asarray(a) + np.pi) % (2 * np.pi) - np.pi


__all__ = [
    "backproject_to_heights",
    "cal3ds2",
    "pinhole",
    "project_world",
    "rigid_2d",
    "rot2",
    "triangulate",
    "triangulate_many",
    "undistort_normalized",
    "world_rays",
    "wrap_angle",
]
