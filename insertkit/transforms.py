"""Small SE(3) helpers shared by every layer: 4x4 float64 homogeneous matrices named `a_T_b`."""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

Mat4 = NDArray[np.float64]


def rot_x(angle: float) -> NDArray[np.float64]:
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def rot_y(angle: float) -> NDArray[np.float64]:
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def rot_z(angle: float) -> NDArray[np.float64]:
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def rpy_to_rot(roll: float, pitch: float, yaw: float) -> NDArray[np.float64]:
    """ROS convention: R = Rz(yaw) Ry(pitch) Rx(roll)."""
    return rot_z(yaw) @ rot_y(pitch) @ rot_x(roll)


def make_T(rot: ArrayLike | None = None, trans: ArrayLike | None = None) -> Mat4:
    T = np.eye(4)
    if rot is not None:
        T[:3, :3] = np.asarray(rot, dtype=float)
    if trans is not None:
        T[:3, 3] = np.asarray(trans, dtype=float)
    return T


def translation(x: float, y: float, z: float) -> Mat4:
    return make_T(trans=(x, y, z))


def inv(T: Mat4) -> Mat4:
    R, p = T[:3, :3], T[:3, 3]
    out = np.eye(4)
    out[:3, :3] = R.T
    out[:3, 3] = -R.T @ p
    return out


def transform_points(T: Mat4, points: ArrayLike) -> NDArray[np.float64]:
    pts = np.asarray(points, dtype=float).reshape(-1, 3)
    return pts @ T[:3, :3].T + T[:3, 3]


def rot_to_quat_wxyz(R: ArrayLike) -> NDArray[np.float64]:
    """Rotation matrix to a unit quaternion (w, x, y, z) with w >= 0."""
    R = np.asarray(R, dtype=float)
    tr = np.trace(R)
    if tr > 0:
        s = 2.0 * np.sqrt(tr + 1.0)
        q = [0.25 * s, (R[2, 1] - R[1, 2]) / s, (R[0, 2] - R[2, 0]) / s, (R[1, 0] - R[0, 1]) / s]
    elif R[0, 0] > R[1, 1] and R[0, 0] > R[2, 2]:
        s = 2.0 * np.sqrt(1.0 + R[0, 0] - R[1, 1] - R[2, 2])
        q = [(R[2, 1] - R[1, 2]) / s, 0.25 * s, (R[0, 1] + R[1, 0]) / s, (R[0, 2] + R[2, 0]) / s]
    elif R[1, 1] > R[2, 2]:
        s = 2.0 * np.sqrt(1.0 + R[1, 1] - R[0, 0] - R[2, 2])
        q = [(R[0, 2] - R[2, 0]) / s, (R[0, 1] + R[1, 0]) / s, 0.25 * s, (R[1, 2] + R[2, 1]) / s]
    else:
        s = 2.0 * np.sqrt(1.0 + R[2, 2] - R[0, 0] - R[1, 1])
        q = [(R[1, 0] - R[0, 1]) / s, (R[0, 2] + R[2, 0]) / s, (R[1, 2] + R[2, 1]) / s, 0.25 * s]
    qa = np.asarray(q)
    qa /= np.linalg.norm(qa)
    return qa if qa[0] >= 0 else -qa


def quat_wxyz_to_rot(q: ArrayLike) -> NDArray[np.float64]:
    w, x, y, z = np.asarray(q, dtype=float) / np.linalg.norm(q)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


def so3_log(R: ArrayLike) -> NDArray[np.float64]:
    """Rotation vector (axis * angle) of a rotation matrix, robust near 0 and pi.

    Scalar work is done on Python floats: this runs every control cycle and NumPy's per-call overhead on
    3-element arrays would dominate it.
    """
    R = np.asarray(R, dtype=float)
    r = R.tolist()
    cos_theta = min(1.0, max(-1.0, (r[0][0] + r[1][1] + r[2][2] - 1.0) / 2.0))
    theta = float(np.arccos(cos_theta))
    w = np.array([r[2][1] - r[1][2], r[0][2] - r[2][0], r[1][0] - r[0][1]])
    if theta < 1e-9:
        return 0.5 * w
    if np.pi - theta < 1e-6:
        # Near pi the antisymmetric part vanishes; read the axis from the symmetric part.
        axis = np.sqrt(np.maximum((np.diag(R) + 1.0) / 2.0, 0.0))
        k = int(np.argmax(axis))
        axis[k] = np.sqrt((R[k, k] + 1.0) / 2.0)
        for j in range(3):
            if j != k:
                axis[j] = (R[k, j] + R[j, k]) / (4.0 * axis[k])
        return theta * axis / np.linalg.norm(axis)
    return (theta / (2.0 * float(np.sin(theta)))) * w


def so3_exp(w: ArrayLike) -> NDArray[np.float64]:
    """Rodrigues' formula, written out on floats (it runs every control cycle)."""
    x, y, z = (float(v) for v in np.ravel(w))
    theta = (x * x + y * y + z * z) ** 0.5
    if theta < 1e-12:
        return np.eye(3)
    x, y, z = x / theta, y / theta, z / theta
    s, c = float(np.sin(theta)), float(np.cos(theta))
    v = 1.0 - c
    return np.array(
        [
            [c + x * x * v, x * y * v - z * s, x * z * v + y * s],
            [y * x * v + z * s, c + y * y * v, y * z * v - x * s],
            [z * x * v - y * s, z * y * v + x * s, c + z * z * v],
        ]
    )


def pose_to_dict(T: Mat4) -> dict[str, list[float]]:
    """The serialized pose form of the design: explicit keys, never an unlabeled 7-vector."""
    return {"xyz": [float(v) for v in T[:3, 3]], "quat_wxyz": [float(v) for v in rot_to_quat_wxyz(T[:3, :3])]}


def pose_from_dict(d: dict) -> Mat4:
    return make_T(quat_wxyz_to_rot(d["quat_wxyz"]), d["xyz"])


def pose7_to_T(pose: ArrayLike) -> Mat4:
    """World xyz + quaternion wxyz (an observation's `tcp_pose`) -> 4x4."""
    p = np.asarray(pose, dtype=float).reshape(7)
    return make_T(quat_wxyz_to_rot(p[3:]), p[:3])


def angle_between(a: ArrayLike, b: ArrayLike) -> float:
    a = np.asarray(a, dtype=float)
    b = np.asarray(b, dtype=float)
    c = np.dot(a, b) / (np.linalg.norm(a) * np.linalg.norm(b))
    return float(np.arccos(np.clip(c, -1.0, 1.0)))
