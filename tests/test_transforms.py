import numpy as np

from insertkit.transforms import (
    inv,
    pose_from_dict,
    pose_to_dict,
    quat_wxyz_to_rot,
    rot_to_quat_wxyz,
    so3_exp,
    so3_log,
)


def test_so3_exp_log_round_trip_including_near_pi():
    rng = np.random.default_rng(0)
    for angle in [*rng.uniform(0, 3.1, 200), 0.0, 1e-10, np.pi - 1e-7]:
        axis = rng.normal(size=3)
        w = angle * axis / np.linalg.norm(axis)
        R = so3_exp(w)
        assert np.allclose(R @ R.T, np.eye(3), atol=1e-12) and np.isclose(np.linalg.det(R), 1.0)
        back = so3_log(R)
        assert np.allclose(back, w, atol=1e-6) or (np.allclose(back, -w, atol=1e-6) and angle > 3.14)


def test_quaternion_and_pose_dict_round_trip():
    rng = np.random.default_rng(1)
    for _ in range(50):
        R = so3_exp(rng.normal(size=3))
        q = rot_to_quat_wxyz(R)
        assert q[0] >= 0 and np.allclose(quat_wxyz_to_rot(q), R)
        T = np.eye(4)
        T[:3, :3], T[:3, 3] = R, rng.normal(size=3)
        assert np.allclose(pose_from_dict(pose_to_dict(T)), T)
        assert np.allclose(inv(T) @ T, np.eye(4))
