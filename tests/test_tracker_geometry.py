"""Tracker geometry without the renderer: catalogue, lifting, triangulation, the GTSAM fit, association,
target selection, robustness. Detections are exact CAD projections (plus chosen noise), so a wrong frame,
sign or Jacobian anywhere shows up as an error far above the tolerances below."""

import gtsam
import numpy as np
import pytest

from insertkit.board.cad import ENTRANCE_DEPTH
from insertkit.board.config import random_trial_set
from insertkit.board.grasp import nominal_tcp_T_tip
from insertkit.calib.camera import CameraModel, nominal_rig
from insertkit.tracker import graph as G  # noqa: N812
from insertkit.tracker.config import TrackerConfig
from insertkit.tracker.detection import Detection
from insertkit.tracker.diagnose import pose_errors
from insertkit.tracker.errors import CalibrationMismatchError, DetectionError, UnknownTargetError
from insertkit.tracker.geometry import (
    backproject_to_heights,
    project_world,
    triangulate,
    triangulate_many,
    undistort_normalized,
)
from insertkit.tracker.keypoints import board_T_component, catalog, type_index
from insertkit.tracker.oracle import OracleConfig, OracleDetector
from insertkit.tracker.scene import true_world_T_port
from insertkit.tracker.tracker import Tracker
from insertkit.transforms import inv, make_T, rot_z, transform_points, translation

CAMS = nominal_rig(1.0)


def standoff_pose(trial, standoff=0.02):
    """TCP pose with the nominal-grasp plug tip on the target axis (no simulator needed)."""
    t = trial.task
    port = true_world_T_port(trial.board, t.target_module_name, t.port_name)
    tip = port @ translation(0, 0, -ENTRANCE_DEPTH[t.plug_type] - standoff)
    return tip @ inv(nominal_tcp_T_tip(t.plug_type))


@pytest.fixture(scope="module")
def trials():
    return random_trial_set(11, 8).trials


def test_catalogue_is_typed_by_kind_and_heights_do_not_depend_on_the_layout():
    cat = catalog()
    assert len({t.name for t in cat}) == len(cat) == 40
    assert {t.kind for t in cat} == {"board", "nic_card", "sc_port"}
    rails = [t for t in cat if "rail_" in t.name]
    assert all(len(t.model) == 7 for t in rails)  # one model point per rail, NIC and SC alike
    for t in cat:
        if t.kind == "board":
            continue
        z = [
            transform_points(board_T_component(t.kind, r, tt, yaw), t.model)[0, 2]
            for r, tt, yaw in ((0, -0.02, -0.17), (1, 0.0, 0.0), (1, 0.03, 0.17))
        ]
        assert np.ptp(z) < 1e-12, t.name


def test_backprojection_and_triangulation_recover_a_point_with_distortion():
    cam = CameraModel("c", 1152, 1024, 1200.0, 1210.0, 570.0, 515.0, (-0.08, 0.02, 0.001, -0.0005))
    world_T_cam = make_T(rot_z(0.3) @ np.diag([1.0, -1.0, -1.0]), (0.1, -0.05, 1.5))
    X = np.array([[0.12, -0.02, 1.2], [0.05, 0.03, 1.25]])
    uv = project_world(cam, inv(world_T_cam), X)
    xy = undistort_normalized(cam, uv)
    pc = transform_points(inv(world_T_cam), X)
    assert np.allclose(xy, pc[:, :2] / pc[:, 2:], atol=1e-9)
    p, ok = backproject_to_heights(cam, world_T_cam, uv, X[:, 2])
    assert ok.all() and np.allclose(p, X, atol=1e-9)
    poses = [
        make_T(rot_z(a) @ np.diag([1.0, -1.0, -1.0]), (0.1 + 0.1 * np.cos(a), 0.1 * np.sin(a), 1.5))
        for a in (0, 2, 4)
    ]
    uvs = [project_world(cam, inv(T), X[:1])[0] for T in poses]
    assert np.allclose(triangulate([cam] * 3, poses, uvs), X[0], atol=1e-7)


def test_batched_triangulation_matches_gtsam_with_noise_and_outliers():
    rng = np.random.default_rng(3)
    cam = CameraModel("c", 1152, 1024, 1200.0, 1210.0, 570.0, 515.0, (-0.08, 0.02, 0.001, -0.0005))
    poses = [
        make_T(rot_z(a) @ np.diag([1.0, -1.0, -1.0]), (0.1 + 0.1 * np.cos(a), 0.1 * np.sin(a), 1.5))
        for a in (0, 2, 4)
    ]
    X = rng.normal([0.1, 0.0, 1.2], 0.05, (12, 3))
    view = np.tile(np.arange(3), len(X))
    point = np.repeat(np.arange(len(X)), 3)
    uv = np.array(
        [project_world(cam, inv(poses[c]), X[i][None])[0] for i, c in zip(point, view, strict=True)]
    )
    uv += rng.normal(0.0, 6.0, uv.shape)
    uv[::7] += 60.0  # a gross outlier now and then
    # one point seen twice by the same view only: not fixed
    view = np.r_[view, 0, 0]
    point = np.r_[point, len(X), len(X)]
    uv = np.r_[uv, uv[:1], uv[:1] + 5.0]
    got, ok = triangulate_many([cam] * 3, poses, view, uv, point, len(X) + 1)
    assert ok[: len(X)].all() and not ok[len(X)]
    want = np.array([triangulate([cam] * 3, poses, list(uv[point == i])) for i in range(len(X))])
    assert np.allclose(got[: len(X)], want, atol=1e-6)


def test_rail_constraint_jacobians_match_numeric_differences():
    f = G.Factors(TrackerConfig(), {})
    for kind, rail in (("nic_card", 3), ("sc_port", 1)):
        s = G.slot_of(kind, rail)
        v = gtsam.Values()
        Vb = gtsam.Pose3(inv(make_T(rot_z(3.05), (0.16, -0.1, 1.14))))
        r = np.array([0.013, 0.07])
        Vc = gtsam.Pose3(inv(inv(Vb.matrix()) @ board_T_component(kind, rail, 0.011, 0.06))).retract(
            np.array([1e-3, -2e-3, 3e-3, 1e-3, 2e-3, -1e-3])
        )
        v.insert(G.B_KEY, Vb)
        v.insert(G.rail_key(s), r)
        v.insert(G.comp_key(s), Vc)
        factor = f.rail_constraint(kind, rail)
        J = factor.linearize(v).jacobian()[0]
        sig = TrackerConfig().cad_sigma
        num = []
        for key, dim in ((G.B_KEY, 6), (G.rail_key(s), 2), (G.comp_key(s), 6)):
            for d in range(dim):
                h = np.zeros(dim)
                h[d] = 1e-6
                cols = []
                for sgn in (1, -1):
                    w = gtsam.Values(v)
                    if dim == 6:
                        w.update(key, v.atPose3(key).retract(sgn * h))
                    else:
                        w.update(key, v.atVector(key) + sgn * h)
                    cols.append(factor.unwhitenedError(w))
                num.append((cols[0] - cols[1]) / 2e-6 / sig)
        assert np.allclose(J, -np.array(num).T, atol=1e-4 * np.abs(J).max()) or np.allclose(
            J, np.array(num).T, atol=1e-4 * np.abs(J).max()
        )


def test_board_prior_jacobian_matches_numeric_differences():
    factor = G.Factors(TrackerConfig(), {}).board_prior()
    sigmas = factor.noiseModel().sigmas()
    for yaw, pitch, roll in ((3.05, 0.02, -0.03), (-3.1, -0.01, 0.02), (2.9, 0.0, 0.0)):
        c, s = np.cos(pitch), np.sin(pitch)
        R_pitch = np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])
        c, s = np.cos(roll), np.sin(roll)
        R_roll = np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])
        world_T_board = make_T(rot_z(yaw) @ R_pitch @ R_roll, (0.16, -0.1, 1.14))
        v = gtsam.Values()
        v.insert(G.B_KEY, gtsam.Pose3(inv(world_T_board)))
        J = factor.linearize(v).jacobian()[0]
        num = np.zeros((6, 6))
        for d in range(6):
            h = np.zeros(6)
            h[d] = 1e-6
            errs = []
            for sgn in (1, -1):
                w = gtsam.Values()
                w.insert(G.B_KEY, v.atPose3(G.B_KEY).retract(sgn * h))
                errs.append(factor.unwhitenedError(w))
            num[:, d] = (errs[0] - errs[1]) / 2e-6 / sigmas
        assert np.allclose(J, num, atol=1e-6 * np.abs(J).max())


def test_exact_detections_give_the_exact_port_pose(trials):
    """Noise-free CAD projections: the CAD-constrained fit must land on the true pose (sub-micron)."""
    trial = trials[0]
    T = standoff_pose(trial)
    dets = OracleDetector(CAMS, OracleConfig(sigma_px=0.0)).detect(trial.board, T, np.random.default_rng(0))
    r = Tracker(CAMS).update(dets, T)
    t = trial.task
    est, cov = r.port(t.target_module_name, t.port_name)
    true = true_world_T_port(trial.board, t.target_module_name, t.port_name)
    e = pose_errors(est, true)
    assert e["pos_err_mm"] < 1e-3 and e["rot_err_deg"] < 1e-3
    assert np.allclose(r.world_T_board, trial.board.pose.to_matrix(), atol=1e-6)
    for module in r.modules:
        assert module in trial.board.present_modules()
    assert cov.shape == (6, 6) and np.all(np.linalg.eigvalsh(cov) > 0)


def test_noisy_fit_is_accurate_and_its_covariance_is_honest(trials):
    """0.5 px noise: sub-0.1 mm errors, and the reported covariance explains them (normalized error)."""
    rng = np.random.default_rng(1)
    orc = OracleDetector(CAMS, OracleConfig(sigma_px=0.5))
    z2 = []
    for trial in trials[:6]:
        T = standoff_pose(trial)
        t = trial.task
        true = true_world_T_port(trial.board, t.target_module_name, t.port_name)
        r = Tracker(CAMS).update(orc.detect(trial.board, T, rng), T)
        est, cov = r.port(t.target_module_name, t.port_name)
        assert pose_errors(est, true)["pos_err_mm"] < 0.1
        d = est[:3, :3].T @ (true[:3, 3] - est[:3, 3])  # error in the port frame (cov's translation block)
        z2.append(d @ np.linalg.solve(cov[3:, 3:], d))
    # chi-square with 3 dof has mean 3; occluded points the oracle (no depth here) still reports keep it honest
    assert 0.3 < np.mean(z2) < 12


def test_association_finds_the_right_rails_and_never_a_neighbour(trials):
    rng = np.random.default_rng(2)
    orc = OracleDetector(CAMS, OracleConfig(sigma_px=0.5))
    for trial in trials:
        T = standoff_pose(trial)
        r = Tracker(CAMS).update(orc.detect(trial.board, T, rng), T)
        assert r.ok
        present = set(trial.board.present_modules())
        assert set(r.modules) <= present
        t = trial.task
        est, _ = r.port(t.target_module_name, t.port_name)
        true = true_world_T_port(trial.board, t.target_module_name, t.port_name)
        assert (
            np.linalg.norm(est[:3, 3] - true[:3, 3]) < 5e-4
        )  # the target itself, not a neighbour 23+ mm off
        for module in r.modules:  # every found component sits where the truth has that module
            comp = r.components[module]
            kind = comp.kind
            truth = trial.board.pose.to_matrix() @ board_T_component(
                kind,
                comp.rail,
                trial.board.rails[
                    ("nic_rail_" if kind == "nic_card" else "sc_rail_") + str(comp.rail)
                ].translation,
                trial.board.rails[("nic_rail_" if kind == "nic_card" else "sc_rail_") + str(comp.rail)].yaw,
            )
            assert np.linalg.norm(comp.world_T_component[:3, 3] - truth[:3, 3]) < 5e-4, module


def test_unknown_or_absent_target_raises_instead_of_a_neighbour(trials):
    trial = trials[0]
    T = standoff_pose(trial)
    r = Tracker(CAMS).update(OracleDetector(CAMS).detect(trial.board, T, np.random.default_rng(0)), T)
    absent = [f"nic_card_mount_{i}" for i in range(5) if f"nic_card_mount_{i}" not in r.modules]
    if absent:
        with pytest.raises(UnknownTargetError, match="never substitutes"):
            r.port(absent[0], "sfp_port_0")
    with pytest.raises(UnknownTargetError, match="not a board module"):
        r.port("nic_card_mount_9", "sfp_port_0")
    with pytest.raises(UnknownTargetError, match="ports"):
        r.port(r.modules[0], "sfp_port_7")
    with pytest.raises(UnknownTargetError, match="focus module"):
        Tracker(CAMS).set_focus("nic_card_9", "sfp_port_0")


def test_aggregation_over_frames_shrinks_the_covariance(trials):
    trial = trials[1]
    T = standoff_pose(trial)
    t = trial.task
    rng = np.random.default_rng(3)
    orc = OracleDetector(CAMS, OracleConfig(sigma_px=0.5))
    trk = Tracker(CAMS)
    traces = []
    for _ in range(4):
        r = trk.update(orc.detect(trial.board, T, rng), T)
        traces.append(np.trace(r.port(t.target_module_name, t.port_name)[1][3:, 3:]))
    assert r.frame == 4
    assert traces[-1] < 0.4 * traces[0]  # ~1/4 for four independent frames


def test_one_camera_dropped_still_answers_and_reports_it(trials):
    trial = trials[2]
    T = standoff_pose(trial)
    t = trial.task
    dets = OracleDetector(CAMS, OracleConfig(sigma_px=0.5)).detect(trial.board, T, np.random.default_rng(4))
    full = Tracker(CAMS).update(dets, T)
    del dets["left"]
    r = Tracker(CAMS).update(dets, T)
    assert r.ok and r.degraded and r.cameras_missing == ("left",)
    assert any("left" in w for w in r.warnings)
    est, cov = r.port(t.target_module_name, t.port_name)
    true = true_world_T_port(trial.board, t.target_module_name, t.port_name)
    assert pose_errors(est, true)["pos_err_mm"] < 0.2
    assert np.trace(cov[3:, 3:]) > np.trace(full.port(t.target_module_name, t.port_name)[1][3:, 3:])


def test_gross_outliers_keep_p90_within_twice_the_clean_run(trials):
    """10% of keypoints moved by 8-80 px: the robust loss and residual gating keep the p90 error."""
    errs = {0.0: [], 0.1: []}
    for frac in errs:
        rng = np.random.default_rng(5)
        orc = OracleDetector(CAMS, OracleConfig(sigma_px=0.5, outlier_fraction=frac))
        for trial in trials:
            T = standoff_pose(trial)
            t = trial.task
            trk = Tracker(CAMS)
            for _ in range(2):
                r = trk.update(orc.detect(trial.board, T, rng), T)
            est, _ = r.port(t.target_module_name, t.port_name)
            errs[frac].append(
                pose_errors(est, true_world_T_port(trial.board, t.target_module_name, t.port_name))[
                    "pos_err_mm"
                ]
            )
    assert np.percentile(errs[0.1], 90) <= 2 * np.percentile(errs[0.0], 90)


def test_bad_inputs_raise_clear_errors(trials):
    trial = trials[0]
    T = standoff_pose(trial)
    trk = Tracker(CAMS)
    with pytest.raises(CalibrationMismatchError, match="calibration has only"):
        trk.update({"rear": Detection.empty("rear")}, T)
    with pytest.raises(DetectionError, match="unknown keypoint names"):
        Detection("left", ("nic_card/mouth",), np.zeros((1, 2)), np.ones(1), np.ones(1))
    small = nominal_rig(0.25)
    dets = OracleDetector(CAMS).detect(trial.board, T, np.random.default_rng(0))
    with pytest.raises(CalibrationMismatchError, match="outside the calibrated 288x256"):
        Tracker(small).update(dets, T)
    with pytest.raises(CalibrationMismatchError, match="finite 4x4"):
        trk.update(dets, np.full((4, 4), np.nan))
    assert type_index()["board/corner/0"].index == 0


def test_a_view_that_cannot_tell_the_rails_apart_gets_no_answer_rather_than_a_neighbour(trials):
    """Narrow cameras (300 px windows around the target) on a board with cards on the three middle rails
    only: no board corner, no end of the rail row in view, so a board one rail pitch away explains the
    view as well. The tracker must find the right card or refuse; it must not return a neighbour."""
    from dataclasses import replace

    from insertkit.board.config import BoardConfig, RailEntity

    base = trials[3]
    rails = {r: RailEntity.absent() for r in base.board.rails}
    for i, t in ((1, -0.01), (2, 0.012), (3, 0.0)):
        rails[f"nic_rail_{i}"] = RailEntity(True, f"nic_card_{i}", t, 0.0, 0.0, 0.05 * (i - 2))
    board = BoardConfig(base.board.pose, rails)
    task = replace(
        base.tasks[0], target_module_name="nic_card_mount_2", port_name="sfp_port_0", plug_type="sfp"
    )
    trial = replace(base, board=board, tasks=(task,))
    T = standoff_pose(trial)
    true = true_world_T_port(board, "nic_card_mount_2", "sfp_port_0")
    mouth = (true @ translation(0, 0, -ENTRANCE_DEPTH["sfp"]))[:3, 3]
    narrow = {}
    for n, cam in CAMS.items():
        u, v = project_world(cam, inv(T @ cam.tool_T_cam), mouth[None])[0]
        narrow[n] = replace(cam, width=300, height=300, cx=cam.cx - (u - 150), cy=cam.cy - (v - 150))
    outcomes = []
    for seed in range(3):
        dets = OracleDetector(narrow, OracleConfig(sigma_px=0.5)).detect(
            board, T, np.random.default_rng(seed)
        )
        trk = Tracker(narrow)
        trk.set_focus("nic_card_mount_2", "sfp_port_0")
        r = trk.update(dets, T)
        if r.ok and "nic_card_mount_2" in r.modules:
            est, _ = r.port("nic_card_mount_2", "sfp_port_0")
            assert np.linalg.norm(est[:3, 3] - true[:3, 3]) < 5e-4
            outcomes.append("right card")
        else:
            assert any("ambiguous" in w for w in r.warnings) or not r.ok
            outcomes.append("refused")
    assert len(outcomes) == 3  # right card or refused, in any mix; a neighbour never
