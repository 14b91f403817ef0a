"""Calibration building blocks: the ChArUco target, detection on a synthetic image, the projection
Jacobians the refinement relies on (against GTSAM and finite differences), the robust loss."""

import gtsam
import numpy as np
import pytest

from insertkit.calib.detect import detect_image
from insertkit.calib.errors import TargetDefinitionError
from insertkit.calib.projection import project_chain
from insertkit.calib.refine import _robustify
from insertkit.calib.target import CharucoTarget
from insertkit.transforms import make_T, so3_exp


def test_detection_on_the_printed_board_is_exact():
    t = CharucoTarget()
    img = t.image(px_per_square=40)
    ids, pts = detect_image(img, t)
    assert len(ids) == t.n_corners
    # the image maps target x, y (m) to pixels with centres at integers: px = x / (sq / 40) - 0.5
    expected = t.corners[ids, :2] / (t.square_length / 40) - 0.5
    assert np.abs(pts - expected).max() < 0.05


def test_no_board_no_corners():
    ids, pts = detect_image(np.full((200, 300), 128, np.uint8), CharucoTarget())
    assert len(ids) == 0 and pts.shape == (0, 2)


def test_target_round_trip_and_errors():
    t = CharucoTarget(10, 7, 0.03, 0.02, "DICT_5X5_100")
    assert CharucoTarget.from_dict(t.to_dict()) == t
    with pytest.raises(TargetDefinitionError, match="marker_length"):
        CharucoTarget(marker_length=0.03)
    with pytest.raises(TargetDefinitionError, match="dictionary"):
        CharucoTarget(dictionary="DICT_NOPE")
    with pytest.raises(TargetDefinitionError, match="unknown field"):
        CharucoTarget.from_dict({"type": "charuco", "squares": 3})
    with pytest.raises(TargetDefinitionError, match="has only 50"):
        CharucoTarget(squares_x=12, squares_y=9, dictionary="DICT_4X4_50")


def _setup():
    rng = np.random.default_rng(3)
    cal = np.array([1200.0, 1190.0, 0.0, 570.0, 510.0, -0.1, 0.05, 0.001, -0.002])
    X = make_T(so3_exp([0.3, -1.2, 0.4]), (0.1, -0.05, -0.2))
    T = make_T(so3_exp([2.9, 0.1, 0.2]), (0.35, 0.05, 0.3))
    B = T @ X @ make_T(so3_exp([0.2, -0.1, 0.05]), (-0.05, -0.03, 0.3))
    P = np.column_stack([rng.uniform(0, 0.2, (6, 2)), np.zeros(6)])
    return cal, X, B, T, P


def test_projection_matches_gtsam_cal3ds2():
    cal, X, B, T, P = _setup()
    uv = project_chain(cal, X, B, T, P).uv
    cam = gtsam.PinholeCameraCal3DS2(gtsam.Pose3(T @ X), gtsam.Cal3DS2(*cal))
    ref = np.array([cam.project((B @ np.r_[p, 1])[:3]) for p in P])
    assert np.abs(uv - ref).max() < 1e-9


def test_jacobians_match_finite_differences_of_gtsam_retract():
    cal, X, B, T, P = _setup()
    cp = project_chain(cal, X, B, T, P, jacobians=True)
    eps = 1e-6
    for i in range(9):
        d = np.zeros(9)
        d[i] = eps
        num = (project_chain(cal + d, X, B, T, P).uv - project_chain(cal - d, X, B, T, P).uv) / (2 * eps)
        assert np.abs(num - cp.d_cal[:, :, i]).max() < 1e-5 * max(1.0, np.abs(num).max())
    for i in range(6):
        d = np.zeros(6)
        d[i] = eps
        Xp, Xm = gtsam.Pose3(X).retract(d).matrix(), gtsam.Pose3(X).retract(-d).matrix()
        Bp, Bm = gtsam.Pose3(B).retract(d).matrix(), gtsam.Pose3(B).retract(-d).matrix()
        nX = (project_chain(cal, Xp, B, T, P).uv - project_chain(cal, Xm, B, T, P).uv) / (2 * eps)
        nB = (project_chain(cal, X, Bp, T, P).uv - project_chain(cal, X, Bm, T, P).uv) / (2 * eps)
        assert np.abs(nX - cp.d_tool_T_cam[:, :, i]).max() < 1e-3
        assert np.abs(nB - cp.d_base_T_target[:, :, i]).max() < 1e-3


def test_robust_residual_is_the_huber_loss_of_gtsam():
    k = 2.5
    huber = gtsam.noiseModel.mEstimator.Huber.Create(k)
    e = np.array([[0.3, -0.4], [3.0, 4.0], [10.0, 0.0], [0.0, -2.4]])
    n, s, _ = _robustify(e, k)
    for ei, si, ni in zip(e, s, n, strict=True):
        assert 0.5 * np.sum((si * ei) ** 2) == pytest.approx(huber.loss(ni), rel=1e-12)
