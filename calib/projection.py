"""Vectorized projection through the robot chain with analytic Jacobians (the refinement's inner loop).

Model (OpenCV's, with skew 0: plumb_bob k1 k2 p1 p2 = GTSAM Cal3DS2, + k3, or rational): a target point p seen in view v by camera c
lands at  uv = K_c(distort(pi(cam_T_base_v p_base)))  with  cam_T_base_v = inv(base_T_tcp_v tool_T_cam_c)
and  p_base = base_T_target p.  Jacobians follow GTSAM's right perturbation: X (+) xi = X Exp(xi),
xi = [rotation; translation]; the calibration's tangent is its vector (fx, fy, s, u0, v0, *dist), the
distortion terms in OpenCV's order (4, 5 or 8 of k1 k2 p1 p2 k3 k4 k5 k6).
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from insertkit.transforms import Mat4

CAL_NAMES = ("fx", "fy", "s", "cx", "cy", "k1", "k2", "p1", "p2", "k3", "k4", "k5", "k6")  # the longest


def skew(v: NDArray[np.float64]) -> NDArray[np.float64]:
    """(N, 3) -> (N, 3, 3) cross-product matrices."""
    v = np.atleast_2d(v)
    z = np.zeros(len(v))
    return np.stack(
        [
            np.stack([z, -v[:, 2], v[:, 1]], -1),
            np.stack([v[:, 2], z, -v[:, 0]], -1),
            np.stack([-v[:, 1], v[:, 0], z], -1),
        ],
        -2,
    )


@dataclass
class Projection:
    uv: NDArray[np.float64]  # (N, 2)
    depth: NDArray[np.float64]  # (N,) z in the camera frame
    d_cal: NDArray[np.float64] | None = None  # (N, 2, len(cal))
    d_cam: NDArray[np.float64] | None = None  # (N, 2, 3) w.r.t. the point in the camera frame


def project_camera_points(
    cal: NDArray[np.float64], pc: NDArray[np.float64], jacobians: bool = False
) -> Projection:
    """Project (N, 3) camera-frame points with calibration (fx, fy, s, u0, v0, *dist), dist in OpenCV's
    order: k1 k2 p1 p2 (plumb_bob, Cal3DS2's 9-vector), + k3, or + k3 k4 k5 k6 (rational)."""
    cal = np.asarray(cal, dtype=float)
    n_dist = len(cal) - 5
    if n_dist not in (4, 5, 8):
        raise ValueError(f"calibration vector of {len(cal)}: expected 9, 10 or 13 entries")
    fx, fy, s, u0, v0 = (float(c) for c in cal[:5])
    k1, k2, p1, p2, k3, k4, k5, k6 = (float(c) for c in np.r_[cal[5:], np.zeros(8 - n_dist)])
    z = pc[:, 2]
    zs = np.where(np.abs(z) < 1e-9, 1e-9, z)  # cheirality is checked by the caller
    x, y = pc[:, 0] / zs, pc[:, 1] / zs
    r2 = x * x + y * y
    r4, r6 = r2 * r2, r2 * r2 * r2
    num = 1.0 + k1 * r2 + k2 * r4 + k3 * r6
    den = 1.0 + k4 * r2 + k5 * r4 + k6 * r6  # 1 unless rational
    g = num / den
    xd = x * g + 2 * p1 * x * y + p2 * (r2 + 2 * x * x)
    yd = y * g + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y
    uv = np.column_stack([fx * xd + s * yd + u0, fy * yd + v0])
    out = Projection(uv, z)
    if not jacobians:
        return out
    n = len(pc)
    dg = ((k1 + 2 * k2 * r2 + 3 * k3 * r4) * den - num * (k4 + 2 * k5 * r2 + 3 * k6 * r4)) / (den * den)
    dxd_dx = g + 2 * x * x * dg + 2 * p1 * y + 6 * p2 * x
    dxd_dy = 2 * x * y * dg + 2 * p1 * x + 2 * p2 * y
    dyd_dx = 2 * x * y * dg + 2 * p1 * x + 2 * p2 * y
    dyd_dy = g + 2 * y * y * dg + 6 * p1 * y + 2 * p2 * x
    D = np.empty((n, 2, 2))  # d(u, v)/d(x, y)
    D[:, 0, 0] = fx * dxd_dx + s * dyd_dx
    D[:, 0, 1] = fx * dxd_dy + s * dyd_dy
    D[:, 1, 0] = fy * dyd_dx
    D[:, 1, 1] = fy * dyd_dy
    P = np.zeros((n, 2, 3))  # d(x, y)/d(pc)
    P[:, 0, 0] = 1 / zs
    P[:, 0, 2] = -x / zs
    P[:, 1, 1] = 1 / zs
    P[:, 1, 2] = -y / zs
    out.d_cam = D @ P
    C = np.zeros((n, 2, 5 + n_dist))
    C[:, 0, 0] = xd
    C[:, 0, 2] = yd
    C[:, 0, 3] = 1.0
    C[:, 1, 1] = yd
    C[:, 1, 4] = 1.0
    # distortion coefficients: d(xd, yd)/dk then through K
    xy = np.stack([x, y], -1)  # (n, 2)
    dk = np.empty((n, 2, n_dist))
    dk[:, :, 0] = xy * (r2 / den)[:, None]
    dk[:, :, 1] = xy * (r4 / den)[:, None]
    dk[:, 0, 2], dk[:, 1, 2] = 2 * x * y, r2 + 2 * y * y
    dk[:, 0, 3], dk[:, 1, 3] = r2 + 2 * x * x, 2 * x * y
    if n_dist >= 5:
        dk[:, :, 4] = xy * (r6 / den)[:, None]
    if n_dist == 8:
        q = num / (den * den)
        for j, rp in enumerate((r2, r4, r6)):
            dk[:, :, 5 + j] = -xy * (q * rp)[:, None]
    Kmat = np.array([[fx, s], [0.0, fy]])
    C[:, :, 5:] = np.einsum("ij,njk->nik", Kmat, dk)
    out.d_cal = C
    return out


@dataclass
class ChainProjection:
    uv: NDArray[np.float64]
    depth: NDArray[np.float64]
    d_cal: NDArray[np.float64] | None = None  # (N, 2, len(cal))
    d_tool_T_cam: NDArray[np.float64] | None = None  # (N, 2, 6)
    d_base_T_target: NDArray[np.float64] | None = None  # (N, 2, 6)


def project_chain(
    cal: NDArray[np.float64],
    tool_T_cam: Mat4,
    base_T_target: Mat4,
    base_T_tcp: Mat4,
    target_points: NDArray[np.float64],
    jacobians: bool = False,
) -> ChainProjection:
    """Pixels of target points seen from one robot pose, and the Jacobians of the refinement."""
    tcp_T_base = np.eye(4)
    tcp_T_base[:3, :3] = base_T_tcp[:3, :3].T
    tcp_T_base[:3, 3] = -base_T_tcp[:3, :3].T @ base_T_tcp[:3, 3]
    tcp_T_target = tcp_T_base @ base_T_target
    pt = target_points @ tcp_T_target[:3, :3].T + tcp_T_target[:3, 3]  # in the tool frame
    Rx, tx = tool_T_cam[:3, :3], tool_T_cam[:3, 3]
    pc = (pt - tx) @ Rx  # = Rx^T (pt - tx)
    proj = project_camera_points(cal, pc, jacobians)
    out = ChainProjection(proj.uv, proj.depth)
    if not jacobians:
        return out
    n = len(pc)
    dX = np.empty((n, 3, 6))
    dX[:, :, :3] = skew(pc)
    dX[:, :, 3:] = -np.eye(3)
    R_ct = Rx.T @ tcp_T_target[:3, :3]
    dB = np.empty((n, 3, 6))
    dB[:, :, :3] = -R_ct @ skew(target_points)
    dB[:, :, 3:] = R_ct
    out.d_cal = proj.d_cal
    assert proj.d_cam is not None  # asked for with jacobians
    out.d_tool_T_cam = proj.d_cam @ dX
    out.d_base_T_target = proj.d_cam @ dB
    return out


def cal_vector(fx: float, fy: float, cx: float, cy: float, dist: Iterable[float]) -> NDArray[np.float64]:
    """The refinement's calibration vector (fx, fy, s = 0, cx, cy, *dist); 9 entries for plumb_bob (GTSAM
    Cal3DS2's own order), 10 with k3, 13 for the rational model."""
    return np.array([fx, fy, 0.0, cx, cy, *(float(d) for d in dist)])
