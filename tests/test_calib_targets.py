"""Chessboard and circle-grid targets, `calibrate import`, known-intrinsics files, and the real eye-in-hand
set `ric_circle10x10` (ROS-Industrial's, read from ../shared/datasets/ when present; skipped otherwise)."""

import json

import cv2
import numpy as np
import pytest
import yaml

from insertkit.calib.detect import detect_image
from insertkit.calib.errors import CalibrationFileError, CaptureSetError, PoseImageMismatchError
from insertkit.calib.grids import ChessboardTarget, CircleGridTarget
from insertkit.calib.importer import import_capture_set, pose_from_values
from insertkit.calib.known_intrinsics import load_intrinsics, with_mode
from insertkit.calib.target import target_from_dict
from insertkit.tools.cli import main
from insertkit.transforms import make_T, rot_to_quat_wxyz, so3_exp, so3_log
from tests.conftest import REPO

RIC = REPO.parent / "shared" / "datasets" / "ric_circle10x10"
needs_ric = pytest.mark.skipif(not RIC.is_dir(), reason=f"the real capture set is not at {RIC}")
RIC_TARGET = {"type": "circle_grid", "cols": 10, "rows": 10, "spacing": 0.0254, "origin_marker": True}


def _warp(img, angle_deg):
    """The board image rotated about its centre on a larger white canvas (a camera turned about its axis)."""
    h, w = img.shape
    big = np.pad(img, ((h // 2, h // 2), (w // 2, w // 2)), constant_values=255)
    M = cv2.getRotationMatrix2D((big.shape[1] / 2, big.shape[0] / 2), angle_deg, 1.0)
    return cv2.warpAffine(big, M, big.shape[::-1], borderValue=255, flags=cv2.INTER_AREA), M


@pytest.mark.parametrize("angle", [0, 90, 180, 250])
def test_marker_circle_grid_origin_follows_the_large_dot(angle):
    t = CircleGridTarget(6, 6, 0.02, origin_marker=True, dot_diameter=0.009)
    img, M = _warp(t.image(px_per_spacing=40), angle)
    ids, pts = detect_image(img, t)
    assert len(ids) == t.n_corners
    # where dot 0 (the marker) was drawn: one spacing in from the board image's corner, then rotated
    h, w = t.image(px_per_spacing=40).shape
    drawn = np.array([40 + w // 2, 40 + h // 2, 1.0])
    assert np.linalg.norm(pts[0] - M @ drawn) < 1.5
    # right-handed ordering: x step then y step turn clockwise in the image (printed side faces the camera)
    dx, dy = pts[5] - pts[0], pts[30] - pts[0]
    assert dx[0] * dy[1] - dx[1] * dy[0] > 0


def test_chessboard_and_asymmetric_grid_are_found_whole():
    cb = ChessboardTarget(7, 4, 0.03)  # 8 x 5 squares: not symmetric under a half turn
    ids, pts = detect_image(cb.image(30, margin_px=30), cb)
    assert len(ids) == 28
    # corner 0 at the first inner corner: one square plus the margin, pixel centres at integers
    assert np.linalg.norm(pts[0] - (60 - 0.5)) < 1.0
    img, M = _warp(cb.image(30, margin_px=30), 180)  # turned by a half turn: the origin moves with it
    ids, pts = detect_image(img, cb)
    assert np.linalg.norm(pts[0] - M @ np.array([59.5 + 150, 59.5 + 105, 1.0])) < 1.5
    ag = CircleGridTarget(4, 11, 0.02, asymmetric=True, dot_diameter=0.01)
    ids, _ = detect_image(ag.image(40, margin_px=40), ag)
    assert len(ids) == 44
    ids, _ = detect_image(np.full((300, 300), 255, np.uint8), cb)
    assert len(ids) == 0


def test_target_definitions_round_trip_and_errors():
    for t in (
        ChessboardTarget(8, 6, 0.02),
        CircleGridTarget(**{k: v for k, v in RIC_TARGET.items() if k != "type"}),
    ):
        assert target_from_dict(t.to_dict()) == t
    with pytest.raises(Exception, match="unknown field"):
        target_from_dict({"type": "chessboard", "squares": 3})
    with pytest.raises(Exception, match=r"type 'dots' is not known"):
        target_from_dict({"type": "dots"})
    with pytest.raises(Exception, match="only symmetric circle grids"):
        CircleGridTarget(asymmetric=True, origin_marker=True)


def test_pose_conventions_agree_and_are_never_guessed():
    T = make_T(so3_exp([0.3, -0.2, 1.1]), (0.4, -0.1, 0.6))
    q = rot_to_quat_wxyz(T[:3, :3])
    xyz = T[:3, 3].tolist()
    forms = {
        "xyz_quat_wxyz": [*xyz, *q],
        "xyz_quat_xyzw": [*xyz, *q[1:], q[0]],
        "ur_rotvec": [*xyz, *so3_log(T[:3, :3])],
        "matrix4x4": T.reshape(-1).tolist(),
    }
    for conv, v in forms.items():
        assert np.allclose(pose_from_values(v, conv, "p"), T, atol=1e-9), conv
    assert np.allclose(pose_from_values([v * 1000 for v in xyz] + [*q], "xyz_quat_wxyz", "p", 1e-3), T)
    with pytest.raises(CaptureSetError, match=r"6 value\(s\), but --convention xyz_quat_wxyz has 7"):
        pose_from_values(forms["ur_rotvec"], "xyz_quat_wxyz", "pose '3'")
    with pytest.raises(CaptureSetError, match=r"missing \['qw'\]"):
        pose_from_values(dict(zip("x y z qx qy qz".split(), [0] * 6, strict=True)), "xyz_quat_xyzw", "p")


def _small_import_source(tmp_path, n=4):
    t = CircleGridTarget(6, 6, 0.02, origin_marker=True, dot_diameter=0.009)
    (tmp_path / "imgs").mkdir()
    lines = ["id,x,y,z,rx,ry,rz"]
    for i in range(n):
        cv2.imwrite(str(tmp_path / "imgs" / f"img{i}.jpg"), t.image(30, margin_px=30))
        lines.append(f"img{i},0.{i},0.2,0.3,0.0,0.1,0.2")
    (tmp_path / "poses.csv").write_text("\n".join(lines) + "\n")
    (tmp_path / "target.yaml").write_text(yaml.safe_dump(t.to_dict()))
    return t


def test_import_writes_a_capture_set_and_names_every_mismatch(tmp_path, capsys):
    from insertkit.calib.captureset import load_capture_set

    _small_import_source(tmp_path)
    args = ["calibrate", "import", str(tmp_path / "imgs"), "--poses", str(tmp_path / "poses.csv")]
    args += ["--convention", "ur_rotvec", "--target", str(tmp_path / "target.yaml"), "--camera", "static"]
    main([*args, "--setup", "eye_to_hand", "--out", str(tmp_path / "set")])
    cs = load_capture_set(tmp_path / "set")
    assert cs.cameras == ("static",) and cs.setup == {"static": "eye_to_hand"}
    assert [v.id for v in cs.views] == ["img0", "img1", "img2", "img3"]
    assert np.allclose(cs.view("img2").base_T_tcp[:3, 3], [0.2, 0.2, 0.3])
    # an image without a pose and a pose without an image, both named
    (tmp_path / "imgs" / "img3.jpg").rename(tmp_path / "imgs" / "extra.jpg")
    with pytest.raises(SystemExit) as exc:
        main([*args, "--out", str(tmp_path / "set2")])
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert "image(s) without a pose: extra" in err and "pose(s) without an image: img3" in err
    assert not (tmp_path / "set2").exists()
    with pytest.raises(PoseImageMismatchError):
        import_capture_set(
            tmp_path / "imgs", tmp_path / "poses.csv", "ur_rotvec", CircleGridTarget(), tmp_path / "x"
        )


def test_unknown_capture_yaml_key_and_bad_setup_are_errors(tmp_path):
    from insertkit.calib.captureset import load_capture_set

    _small_import_source(tmp_path)
    import_capture_set(tmp_path / "imgs", tmp_path / "poses.csv", "ur_rotvec", CircleGridTarget(6, 6, 0.02,
                       origin_marker=True, dot_diameter=0.009), tmp_path / "set")  # fmt: skip
    meta_path = tmp_path / "set" / "capture.yaml"
    meta = yaml.safe_load(meta_path.read_text())
    meta_path.write_text(yaml.safe_dump({**meta, "setpu": "eye_to_hand"}))
    with pytest.raises(CaptureSetError, match=r"unknown key\(s\) \['setpu'\]"):
        load_capture_set(tmp_path / "set")
    meta_path.write_text(yaml.safe_dump({**meta, "setup": "eye_on_hand"}))
    with pytest.raises(CaptureSetError, match=r"setup 'eye_on_hand' for camera 'camera'"):
        load_capture_set(tmp_path / "set")
    # per camera, for a set that mixes wrist and static cameras
    meta_path.write_text(yaml.safe_dump({**meta, "setup": {"camera": "eye_to_hand"}}))
    assert load_capture_set(tmp_path / "set").setup == {"camera": "eye_to_hand"}
    meta_path.write_text(yaml.safe_dump({**meta, "setup": {"wrist": "eye_in_hand"}}))
    with pytest.raises(CaptureSetError, match=r"setup names camera\(s\) \['wrist'\] that are not in cameras"):
        load_capture_set(tmp_path / "set")


def test_intrinsics_files_in_three_formats(tmp_path):
    K = np.array([[600.0, 0, 319.5], [0, 601.0, 239.5], [0, 0, 1]])
    d = np.array([-0.1, 0.02, 0.001, -0.002, 0.0])
    fs = cv2.FileStorage(str(tmp_path / "cv.yaml"), cv2.FILE_STORAGE_WRITE)
    fs.write("image_width", 640)
    fs.write("image_height", 480)
    fs.write("camera_matrix", K)
    fs.write("distortion_coefficients", d)
    fs.release()
    ros = {
        "image_width": 640,
        "image_height": 480,
        "camera_matrix": {"rows": 3, "cols": 3, "data": K.reshape(-1).tolist()},
        "distortion_model": "plumb_bob",
        "distortion_coefficients": {"rows": 1, "cols": 5, "data": d.tolist()},
    }
    (tmp_path / "ros.yaml").write_text(yaml.safe_dump(ros))
    for name in ("cv.yaml", "ros.yaml"):
        k = load_intrinsics(tmp_path / name, "cam")
        assert (k.fx, k.fy, k.cx, k.cy) == (600.0, 601.0, 319.5, 239.5) and np.allclose(k.dist, d[:4])
        assert with_mode(k, "fixed", (640, 480), "cam").describe().startswith("fixed from")
        with pytest.raises(CalibrationFileError, match="states no uncertainty"):
            with_mode(k, "prior", (640, 480), "cam")
        p = with_mode(k, "prior", (640, 480), "cam", sigma_px=2.0, sigma_dist=0.01)
        assert "prior from" in p.describe() and "from options" in p.describe()
    with pytest.raises(Exception, match=r"intrinsics for 640x480 images, but camera 'cam' captured 320x240"):
        with_mode(k, "fixed", (320, 240), "cam")
    # a nonzero k3 or rational term selects that model; thin-prism terms are refused
    ros["distortion_coefficients"]["data"][4] = 0.05
    (tmp_path / "k3.yaml").write_text(yaml.safe_dump(ros))
    k3 = load_intrinsics(tmp_path / "k3.yaml", "cam")
    assert k3.distortion_model == "k3" and k3.dist[4] == 0.05
    assert "k1 k2 p1 p2 k3" in with_mode(k3, "prior", (640, 480), "cam", 2.0, 0.01).describe()
    ros["distortion_model"] = "rational_polynomial"
    ros["distortion_coefficients"] = {"rows": 1, "cols": 8, "data": [*d.tolist()[:4], 0.05, 0.1, 0.0, 0.0]}
    (tmp_path / "rational.yaml").write_text(yaml.safe_dump(ros))
    assert load_intrinsics(tmp_path / "rational.yaml", "cam").distortion_model == "rational"
    ros["distortion_coefficients"] = {"rows": 1, "cols": 12, "data": [*d.tolist()[:4], *[0.0] * 7, 0.01]}
    (tmp_path / "prism.yaml").write_text(yaml.safe_dump(ros))
    with pytest.raises(CalibrationFileError, match="beyond the rational model's 8"):
        load_intrinsics(tmp_path / "prism.yaml", "cam")
    (tmp_path / "junk.yaml").write_text("a: 1\n")
    with pytest.raises(CalibrationFileError, match="not an insertkit calibration, an OpenCV"):
        load_intrinsics(tmp_path / "junk.yaml", "cam")


@pytest.fixture(scope="module")
def ric_set(tmp_path_factory):
    if not RIC.is_dir():
        pytest.skip(f"the real capture set is not at {RIC}")
    d = tmp_path_factory.mktemp("ric")
    (d / "target.yaml").write_text(yaml.safe_dump(RIC_TARGET))
    main(["calibrate", "import", str(RIC), "--poses", str(RIC), "--exclude", "cal_data.yaml", "--convention",
          "xyz_quat_xyzw", "--target", str(d / "target.yaml"), "--camera", "wrist", "--out", str(d / "set")])  # fmt: skip
    nominal = {
        "image_width": 640,
        "image_height": 480,
        "camera_matrix": {"rows": 3, "cols": 3, "data": [550.0, 0, 320.0, 0, 550.0, 240.0, 0, 0, 1]},
        "distortion_model": "plumb_bob",
        "distortion_coefficients": {"rows": 1, "cols": 5, "data": [0.0] * 5},
    }
    (d / "nominal.yaml").write_text(yaml.safe_dump(nominal))  # the peer's cal_data.yaml intrinsics
    return d


@needs_ric
def test_real_circle_grid_set_end_to_end(ric_set, capsys):
    """The peer's figures on its own real set: estimated intrinsics and the nominal ones held fixed."""
    out = {}
    for label, extra in (
        ("estimated", ["--compare-distortion"]),
        ("fixed", ["--intrinsics", str(ric_set / "nominal.yaml")]),
    ):
        js = ric_set / f"{label}.json"
        main(["calibrate", "run", str(ric_set / "set"), "--out", str(ric_set / f"{label}.yaml"), "--json", str(js),
              *extra])  # fmt: skip
        doc = json.loads(js.read_text())
        assert doc["refinement"]["converged"]
        out[label] = doc["cameras"]["wrist"]
    capsys.readouterr()
    est, fix = out["estimated"], out["fixed"]
    assert est["views_used"] == 15 and fix["views_used"] == 15  # the large dot oriented every image
    assert est["intrinsics_source"] == "estimated" and fix["intrinsics_source"].startswith("fixed from")
    assert fix["intrinsics"]["fx"] == 550.0
    # measured: RMS 1.58 px (estimated), 2.17 px (nominal fixed); chain vs PnP 17.0 mm / 1.02 deg, 15.6 mm /
    # 2.33 deg; the peer's thresholds are 1.5 px, 20 mm, 3 deg
    assert est["rms_px"] < 1.7 and fix["rms_px"] < 2.5
    assert est["chain_vs_pnp"]["mean_mm"] < 20 and est["chain_vs_pnp"]["mean_deg"] < 3
    assert fix["chain_vs_pnp"]["mean_mm"] < 20 and fix["chain_vs_pnp"]["mean_deg"] < 3
    # a real lens: held out, the rational model beats k1 k2 p1 p2 (measured 0.225 vs 0.247 px); solved with
    # plumb_bob as asked (the default; --distortion auto: the slow test below)
    d = est["distortion_models"]
    assert d["winner"] == "rational" and d["used"] == "plumb_bob"
    # the estimated camera is near the nominal one (a wrong grid spacing or origin would not be)
    assert abs(est["intrinsics"]["fx"] - 550) < 30 and abs(est["intrinsics"]["cx"] - 320) < 15


@needs_ric
@pytest.mark.slow
def test_real_set_solved_with_the_rational_model_under_auto(ric_set, capsys):
    """`--distortion auto` on the real set: rational wins held out and the refinement converges with it
    (about 20 s: `pytest -m slow tests/test_calib_targets.py -k rational`)."""
    js = ric_set / "auto.json"
    main(["calibrate", "run", str(ric_set / "set"), "--out", str(ric_set / "auto.yaml"), "--distortion", "auto",
          "--json", str(js), "--no-report"])  # fmt: skip
    capsys.readouterr()
    doc = json.loads(js.read_text())
    cam = doc["cameras"]["wrist"]
    d = cam["distortion_models"]
    # measured: held out 0.2251 px rational, 0.2344 k3, 0.2467 plumb_bob (8.8 % lower); converged in 677
    # iterations; RMS 1.588 px; chain vs PnP 16.9 mm / 1.01 deg
    assert d["winner"] == d["used"] == "rational" and d["gain_vs_plumb_bob"] > 0.05
    assert doc["refinement"]["converged"]
    assert cam["rms_px"] < 1.7 and cam["chain_vs_pnp"]["mean_mm"] < 20 and cam["chain_vs_pnp"]["mean_deg"] < 3
