"""Hand-eye seeds: every OpenCV method (calibrateHandEye: Tsai, Park, Horaud, Andreff, Daniilidis;
calibrateRobotWorldHandEye: Shah, Li), each scored by reprojection error, so the refinement starts from
the one that explains the images best (the methods are known to disagree and sometimes fail)."""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from numpy.typing import NDArray

from insertkit.calib.detect import Detection
from insertkit.transforms import Mat4, inv, make_T, so3_exp, so3_log

HAND_EYE_METHODS = {
    "tsai": cv2.CALIB_HAND_EYE_TSAI,
    "park": cv2.CALIB_HAND_EYE_PARK,
    "horaud": cv2.CALIB_HAND_EYE_HORAUD,
    "andreff": cv2.CALIB_HAND_EYE_ANDREFF,
    "daniilidis": cv2.CALIB_HAND_EYE_DANIILIDIS,
}
ROBOT_WORLD_METHODS = {"shah": cv2.CALIB_ROBOT_WORLD_HAND_EYE_SHAH, "li": cv2.CALIB_ROBOT_WORLD_HAND_EYE_LI}
ALL_METHODS = (*HAND_EYE_METHODS, *ROBOT_WORLD_METHODS)


@dataclass
class Seed:
    method: str
    tool_T_cam: Mat4 | None  # None when the method failed (NaN, exception)
    base_T_target: Mat4 | None
    rms_px: float  # reprojection RMS with the camera's OpenCV intrinsics; inf on failure
    error: str = ""


def mean_pose(poses: list[Mat4]) -> Mat4:
    """Chordal mean of rotations (SVD projection) and arithmetic mean of translations."""
    M = sum(T[:3, :3] for T in poses)
    U, _, Vt = np.linalg.svd(M)
    R = U @ np.diag([1, 1, np.linalg.det(U @ Vt)]) @ Vt
    R = R @ so3_exp(np.mean([so3_log(R.T @ T[:3, :3]) for T in poses], axis=0))
    return make_T(R, np.mean([T[:3, 3] for T in poses], axis=0))


def pose_error(a_T_est: Mat4, a_T_ref: Mat4) -> tuple[float, float]:
    """(translation difference mm, rotation difference deg) between two poses of the same frame."""
    d = inv(a_T_ref) @ a_T_est
    mm = float(np.linalg.norm(a_T_est[:3, 3] - a_T_ref[:3, 3]) * 1000)
    return mm, float(np.rad2deg(np.linalg.norm(so3_log(d[:3, :3]))))


def _valid(T: NDArray[np.float64]) -> bool:
    return bool(np.isfinite(T).all() and abs(np.linalg.det(T[:3, :3]) - 1) < 1e-3)


def reprojection_rms(
    K: NDArray[np.float64],
    dist: NDArray[np.float64],
    tool_T_cam: Mat4,
    base_T_target: Mat4,
    base_T_tcp: dict[str, Mat4],
    detections: list[Detection],
) -> float:
    sq, n = 0.0, 0
    for d in detections:
        cam_T_target = inv(base_T_tcp[d.view_id] @ tool_T_cam) @ base_T_target
        if np.any((d.object_points @ cam_T_target[:3, :3].T + cam_T_target[:3, 3])[:, 2] <= 0):
            return float("inf")
        rv, _ = cv2.Rodrigues(cam_T_target[:3, :3])
        uv, _ = cv2.projectPoints(d.object_points, rv, cam_T_target[:3, 3], K, np.asarray(dist, dtype=float))
        sq += float(((uv.reshape(-1, 2) - d.image_points) ** 2).sum())
        n += len(d.image_points)
    return float(np.sqrt(sq / max(n, 1)))


def opencv_seeds(
    K: NDArray[np.float64],
    dist: NDArray[np.float64],
    cam_T_target: dict[str, Mat4],
    base_T_tcp: dict[str, Mat4],
    detections: list[Detection],
) -> list[Seed]:
    """Run all seven OpenCV solvers on one camera's views; each result is scored by reprojection RMS."""
    ids = [d.view_id for d in detections]
    R_g2b = [base_T_tcp[i][:3, :3] for i in ids]
    t_g2b = [base_T_tcp[i][:3, 3].reshape(3, 1) for i in ids]  # OpenCV wants 3x1 columns
    R_t2c = [cam_T_target[i][:3, :3] for i in ids]
    t_t2c = [cam_T_target[i][:3, 3].reshape(3, 1) for i in ids]
    seeds = []
    for name, method in HAND_EYE_METHODS.items():
        try:
            R, t = cv2.calibrateHandEye(R_g2b, t_g2b, R_t2c, t_t2c, method=method)
            X = make_T(R, np.ravel(t))
        except cv2.error as exc:
            seeds.append(Seed(name, None, None, float("inf"), f"OpenCV error: {str(exc).strip()[:120]}"))
            continue
        seeds.append(_scored(name, X, None, K, dist, cam_T_target, base_T_tcp, detections))
    tcp_T_base = [inv(base_T_tcp[i]) for i in ids]
    for name, method in ROBOT_WORLD_METHODS.items():
        try:
            R_b2w, t_b2w, R_g2c, t_g2c = cv2.calibrateRobotWorldHandEye(
                R_t2c,
                t_t2c,
                [T[:3, :3] for T in tcp_T_base],
                [T[:3, 3].reshape(3, 1) for T in tcp_T_base],
                method=method,
            )
            X = inv(make_T(R_g2c, np.ravel(t_g2c)))  # gripper->cam maps tool points into the camera
            B = inv(make_T(R_b2w, np.ravel(t_b2w)))  # base->world(= target)
        except cv2.error as exc:
            seeds.append(Seed(name, None, None, float("inf"), f"OpenCV error: {str(exc).strip()[:120]}"))
            continue
        seeds.append(_scored(name, X, B, K, dist, cam_T_target, base_T_tcp, detections))
    return seeds


def _scored(
    name: str,
    X: Mat4,
    B: Mat4 | None,
    K: NDArray[np.float64],
    dist: NDArray[np.float64],
    cam_T_target: dict[str, Mat4],
    base_T_tcp: dict[str, Mat4],
    detections: list[Detection],
) -> Seed:
    if not _valid(X) or (B is not None and not _valid(B)):
        return Seed(name, None, None, float("inf"), "returned a non-finite or non-rotation result")
    if B is None:
        B = mean_pose([base_T_tcp[d.view_id] @ X @ cam_T_target[d.view_id] for d in detections])
    rms = reprojection_rms(K, dist, X, B, base_T_tcp, detections)
    return Seed(name, X, B, rms)


def best_seed(seeds: list[Seed]) -> Seed:
    ok = [s for s in seeds if s.tool_T_cam is not None and np.isfinite(s.rms_px)]
    if not ok:
        raise ValueError("every OpenCV hand-eye method failed")
    return min(ok, key=lambda s: s.rms_px)
