"""Lens models in the solve and the file: a rendered eye-to-hand set resampled through a k3 and a rational
lens (calib/synth/lens.py) is solved with `--distortion auto`, which must pick the model by held-out
reprojection, recover the lens and keep plumb_bob for the undistorted renders."""

import numpy as np
import pytest
import yaml

from insertkit.calib.check import check_calibration
from insertkit.calib.errors import CalibrationFileError
from insertkit.calib.handeye import pose_error
from insertkit.calib.io import load_calibration, save_calibration
from insertkit.calib.known_intrinsics import load_intrinsics, with_mode
from insertkit.calib.pipeline import run_calibration
from insertkit.calib.synth.eye_to_hand import EyeToHandOptions, capture_eye_to_hand, load_eye_to_hand_truth
from insertkit.calib.synth.lens import distort_capture_set
from insertkit.tools.cli import main
from insertkit.tracker.calibration import tracker_cameras
from insertkit.tracker.errors import CalibrationMismatchError

K3_LENS = (-0.3, 0.1, 0.0, 0.0, -0.3)
# (1 + 2.7 r2) / (1 + 3 r2): no polynomial of r2 up to r6 matches it over the image
RATIONAL_LENS = (2.7, 0.0, 0.0, 0.0, 0.0, 3.0, 0.0, 0.0)


@pytest.fixture(scope="module")
def sets(tmp_path_factory):
    root = tmp_path_factory.mktemp("lens")
    # the plate nearer and spread wider than the default, so corners reach the image's edges
    capture_eye_to_hand(
        root / "pinhole", seed=0, options=EyeToHandOptions(n_views=12, offset=0.09, height=0.28)
    )
    truth, _ = load_eye_to_hand_truth(root / "pinhole")
    for name, dist in (("k3", K3_LENS), ("rational", RATIONAL_LENS)):
        distort_capture_set(root / "pinhole", root / name, {"static": (truth.K, dist)})
    return root, truth


def _lens_error_px(cam, truth, dist) -> float:
    """Largest pixel difference between the solved and the true lens over the image (corners inset 8 %)."""
    u, v = np.meshgrid(np.linspace(0.08, 0.92, 15) * cam.width, np.linspace(0.08, 0.92, 15) * cam.height)
    pc = np.column_stack(
        [(u.ravel() - truth.cx) / truth.fx, (v.ravel() - truth.cy) / truth.fy, np.ones(u.size)]
    )
    true_uv = type(truth)(
        truth.name, truth.width, truth.height, truth.fx, truth.fy, truth.cx, truth.cy, dist
    ).project(pc)
    return float(np.abs(cam.project(pc) - true_uv).max())


def test_k3_lens_is_chosen_recovered_and_written(sets, tmp_path):
    root, truth = sets
    run = run_calibration(root / "k3", distortion="auto")
    ch = run.distortion_choices["static"]
    cam = run.calibration.cameras["static"]
    # the figures docs/calibrate.md quotes (`pytest tests/test_calib_distortion.py -s`)
    print(f"k3 lens: held out {ch.held_out_rms_px}, winner {ch.winner} ({ch.gain:.1%} below plumb_bob)")
    assert ch.winner == "k3" and cam.distortion_model == "k3"
    assert ch.gain > 0.05  # measured: held out 0.0680 px vs plumb_bob 0.0767 px (11.4 % lower)
    assert run.refined.converged
    assert _lens_error_px(cam, truth, K3_LENS) < 0.5  # measured: 0.19 px (plumb_bob: 1.22 px)
    mm, deg = pose_error(cam.base_T_cam, truth.base_T_cam)
    assert mm < 0.2 and deg < 0.05, (mm, deg)
    out = save_calibration(tmp_path / "k3.yaml", run.calibration)
    d = yaml.safe_load(out.read_text())["cameras"]["static"]
    assert d["model"] == "pinhole-k1k2p1p2k3" and list(d["dist"]) == ["k1", "k2", "p1", "p2", "k3"]
    assert len(d["covariance"]["matrix"]) == 15
    back = load_calibration(out).cameras["static"]
    assert np.allclose(back.dist, cam.dist, rtol=1e-8) and back.distortion_model == "k3"
    doc = yaml.safe_load(out.read_text())
    doc["cameras"]["static"]["covariance"]["order"].remove("k3")  # a plumb_bob order on a k3 camera
    (tmp_path / "bad.yaml").write_text(yaml.safe_dump(doc))
    with pytest.raises(
        CalibrationFileError, match=r"covariance.order must be \[.*'k3'.*\(cameras.static.model\)"
    ):
        load_calibration(tmp_path / "bad.yaml")
    doc["cameras"]["static"]["model"] = "pinhole-fisheye"
    (tmp_path / "bad.yaml").write_text(yaml.safe_dump(doc))
    with pytest.raises(
        CalibrationFileError, match="known models: pinhole-k1k2p1p2, pinhole-k1k2p1p2k3, pinhole-rational"
    ):
        load_calibration(tmp_path / "bad.yaml")
    # the drift check projects with the file's k3 lens: RMS 0.067 px on its own images (the same file with k3
    # dropped: 0.64 px)
    chk = check_calibration(load_calibration(out), root / "k3")
    assert chk.verdict == "ok" and chk.cameras["static"].rms_px < 0.1, chk.cameras["static"]
    # the true k3 lens known (a ROS camera_info) and held fixed: used as given, the mount still found
    info = {
        "image_width": truth.width,
        "image_height": truth.height,
        "camera_matrix": {"rows": 3, "cols": 3, "data": truth.K.reshape(-1).tolist()},
        "distortion_model": "plumb_bob",
        "distortion_coefficients": {"rows": 1, "cols": 5, "data": list(K3_LENS)},
    }
    (tmp_path / "info.yaml").write_text(yaml.safe_dump(info))
    known = with_mode(
        load_intrinsics(tmp_path / "info.yaml", "static"), "fixed", (truth.width, truth.height), "static"
    )
    fixed = run_calibration(root / "k3", known_intrinsics={"static": known}).calibration.cameras["static"]
    assert fixed.dist == K3_LENS and fixed.distortion_model == "k3"
    mm, deg = pose_error(fixed.base_T_cam, truth.base_T_cam)
    assert mm < 0.2 and deg < 0.05, (mm, deg)
    # plumb_bob asked for on the same images: the lens is not captured
    plain = run_calibration(root / "k3", distortion="plumb_bob").calibration.cameras["static"]
    assert plain.distortion_model == "plumb_bob"
    err, err_plain = _lens_error_px(cam, truth, K3_LENS), _lens_error_px(plain, truth, K3_LENS)
    print(f"k3 lens: solved lens error {err:.3f} px with k3, {err_plain:.3f} px with plumb_bob")
    assert err_plain > 2 * err


def test_rational_lens_is_chosen_and_the_tracker_refuses_it(sets, tmp_path, capsys):
    root, truth = sets
    out = tmp_path / "rational.yaml"
    js = tmp_path / "r.json"
    main(
        [
            "calibrate",
            "run",
            str(root / "rational"),
            "--out",
            str(out),
            "--distortion",
            "auto",
            "--json",
            str(js),
            "--no-report",
        ]
    )
    text = capsys.readouterr().out
    assert "winner rational" in text
    rep = yaml.safe_load(js.read_text())["cameras"]["static"]  # JSON is YAML
    d = rep["distortion_models"]
    assert d["winner"] == d["used"] == "rational"
    assert d["held_out_rms_px"]["rational"] < 0.98 * min(
        d["held_out_rms_px"]["k3"], d["held_out_rms_px"]["plumb_bob"]
    )
    cam = load_calibration(out).cameras["static"]
    assert cam.distortion_model == "rational"
    err = _lens_error_px(cam, truth, RATIONAL_LENS)
    print(f"rational lens: held out {d['held_out_rms_px']}, solved lens error {err:.3f} px")
    assert err < 0.5  # measured: 0.22 px (plumb_bob: 1.93 px)
    with pytest.raises(CalibrationMismatchError, match="--distortion plumb_bob"):
        tracker_cameras(out, expect_names=("static",))


def test_undistorted_renders_keep_plumb_bob_under_auto(sets, capsys):
    root, _ = sets
    run = run_calibration(root / "pinhole", distortion="auto")
    assert run.distortion_choices["static"].winner == "plumb_bob"
    assert run.calibration.cameras["static"].distortion_model == "plumb_bob"
    with pytest.raises(SystemExit) as exc:
        main(["calibrate", "run", str(root / "pinhole"), "--distortion", "fisheye"])
    err = capsys.readouterr().err
    assert exc.value.code == 2 and "--distortion" in err and "rational" in err
