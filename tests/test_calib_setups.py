"""Eye-to-hand calibration on a rendered set (a camera fixed on the enclosure floor, the ChArUco plate on
the tool), the same set solved after inverting the poses by hand, the sanity gates (swapped poses, a
static set solved as a wrist one), and known intrinsics against estimated ones on 10 simulated views."""

import json
import shutil

import numpy as np
import pytest
import yaml

from insertkit.calib.errors import DegenerateDataError
from insertkit.calib.gates import check_gates
from insertkit.calib.handeye import pose_error
from insertkit.calib.io import load_calibration
from insertkit.calib.pipeline import run_calibration
from insertkit.calib.synth.eye_to_hand import EyeToHandOptions, capture_eye_to_hand, load_eye_to_hand_truth
from insertkit.tools.cli import main
from insertkit.transforms import inv, pose_from_dict, pose_to_dict


@pytest.fixture(scope="module")
def eth_set(tmp_path_factory):
    out = tmp_path_factory.mktemp("eth") / "set"
    capture_eye_to_hand(out, seed=0, options=EyeToHandOptions(n_views=12))
    return out


@pytest.fixture
def eth_copy(eth_set, tmp_path):
    dst = tmp_path / "set"
    shutil.copytree(eth_set, dst)
    return dst


def _edit(path, fn):
    d = yaml.safe_load(path.read_text())
    fn(d)
    path.write_text(yaml.safe_dump(d, sort_keys=False))


def test_eye_to_hand_meets_the_figures_and_is_written_under_its_names(eth_set, tmp_path, capsys):
    truth, tool_T_target = load_eye_to_hand_truth(eth_set)
    out = tmp_path / "cell.yaml"
    main(["calibrate", "run", str(eth_set), "--out", str(out), "--json", str(tmp_path / "r.json")])
    assert "static   eye_to_hand" in capsys.readouterr().out
    cal = load_calibration(out)
    cam = cal.cameras["static"]
    assert cam.mount == "base" and cal.base_T_target is None
    mm, deg = pose_error(cam.base_T_cam, truth.base_T_cam)
    assert mm < 0.2 and deg < 0.05, (mm, deg)  # measured: 0.020 mm, 0.015 deg
    mm_t, deg_t = pose_error(cal.tool_T_target, tool_T_target)
    assert mm_t < 0.2 and deg_t < 0.05
    assert abs(cam.fx - truth.fx) / truth.fx < 5e-4
    d = yaml.safe_load(out.read_text())
    assert "base_T_cam" in d["cameras"]["static"] and "tool_T_cam" not in d["cameras"]["static"]
    assert "tool_T_target" in d and "base_T_target" not in d
    rep = json.loads((tmp_path / "r.json").read_text())["cameras"]["static"]
    assert rep["setup"] == "eye_to_hand" and rep["sigmas"]["mount_pose"] == "base_T_cam"
    with pytest.raises(ValueError, match="fixed in the cell"):
        cam.project_world(np.eye(4), np.zeros((1, 3)))
    # the drift check of a static camera: its own captures pass; the file's base_T_cam 1 mm off is drift
    main(["calibrate", "check", str(out), str(eth_set)])
    assert "verdict: ok" in capsys.readouterr().out
    moved = yaml.safe_load(out.read_text())
    moved["cameras"]["static"]["base_T_cam"]["xyz"][0] += 0.001
    (tmp_path / "moved.yaml").write_text(yaml.safe_dump(moved, sort_keys=False))
    with pytest.raises(SystemExit) as exc:
        main(["calibrate", "check", str(tmp_path / "moved.yaml"), str(eth_set)])
    text = capsys.readouterr().out
    assert exc.value.code == 1 and "verdict: DRIFTED" in text and "mount (base_T_cam) moved 1.0" in text, text


def test_hand_inverted_poses_give_the_same_answer(eth_set, eth_copy):
    ref = run_calibration(eth_set).calibration.cameras["static"]

    def invert(d):
        for p in d["poses"]:
            p["base_T_tcp"] = pose_to_dict(inv(pose_from_dict(p["base_T_tcp"])))

    _edit(eth_copy / "poses.yaml", invert)
    _edit(eth_copy / "capture.yaml", lambda d: d.pop("setup"))
    by_hand = run_calibration(eth_copy).calibration.cameras["static"]
    assert by_hand.mount == "tool"  # by hand, the answer is labelled tool_T_cam ...
    mm, deg = pose_error(by_hand.tool_T_cam, ref.base_T_cam)  # ... but it is the same pose
    assert mm < 1e-3 and deg < 1e-4
    assert abs(by_hand.fx - ref.fx) < 1e-3


def test_static_set_solved_as_wrist_names_the_setup(eth_copy):
    _edit(eth_copy / "capture.yaml", lambda d: d.pop("setup"))
    with pytest.raises(DegenerateDataError, match="solved as eye_in_hand; if the set is eye_to_hand"):
        run_calibration(eth_copy)


def test_swapped_poses_are_refused_and_named(eth_copy, tmp_path, capsys):
    def swap(d):
        a, b = d["poses"][3], d["poses"][8]
        a["base_T_tcp"], b["base_T_tcp"] = b["base_T_tcp"], a["base_T_tcp"]

    _edit(eth_copy / "poses.yaml", swap)
    out = tmp_path / "cell.yaml"
    with pytest.raises(SystemExit) as exc:
        main(["calibrate", "run", str(eth_copy), "--out", str(out)])
    assert exc.value.code == 1
    err = capsys.readouterr().err.splitlines()
    assert any(line.startswith("refused: static: reprojection RMS") for line in err)
    outlier = next(line for line in err if "far above the median" in line)
    assert "0003" in outlier and "0008" in outlier and "swapped" in outlier
    assert not any(tmp_path.glob("cell*"))  # refused: nothing written
    main(
        ["calibrate", "run", str(eth_copy), "--out", str(out), "--force", "--json", str(tmp_path / "r.json")]
    )
    assert out.is_file()
    assert json.loads((tmp_path / "r.json").read_text())["gates"]["forced"] is True


def test_gates_pass_a_good_calibration_and_name_each_implausible_value(eth_set):
    from dataclasses import replace

    run = run_calibration(eth_set)
    assert check_gates(run) == []
    cam = run.calibration.cameras["static"]
    # issue 14's broken calibration had cx = -482 px; a focal of 30 px is a fish-eye this image is not
    run.calibration.cameras["static"] = replace(cam, cx=-482.0, fx=30.0, fy=30.0)
    failed = {f.gate: f.message for f in check_gates(run)}
    assert set(failed) == {"principal_point", "focal"}
    assert "principal point (-482.0, 239.4) px is outside the 640x480 image" in failed["principal_point"]


def _truth_intrinsics(cams, mode="fixed"):
    from dataclasses import replace

    from insertkit.calib.known_intrinsics import KnownIntrinsics

    out = {}
    for c, m in cams.items():
        k = KnownIntrinsics(m.width, m.height, m.fx, m.fy, m.cx, m.cy, tuple(m.dist), "the truth")
        out[c] = (
            replace(k, mode="prior", sigma=(1.0,) * 4 + (0.01,) * 4, sigma_from="options")
            if mode == "prior"
            else k
        )
    return out


def test_known_intrinsics_fixed_and_as_prior(eth_set, tmp_path):
    truth, _ = load_eye_to_hand_truth(eth_set)
    fixed = run_calibration(eth_set, known_intrinsics=_truth_intrinsics({"static": truth}))
    cam = fixed.calibration.cameras["static"]
    assert (cam.fx, cam.fy, cam.cx, cam.cy) == (truth.fx, truth.fy, truth.cx, truth.cy)
    assert fixed.calibration.info["intrinsics"]["static"] == "fixed from the truth"
    assert fixed.calibration.covariances["static"].sigmas()["fx"] == 0.0  # held: no variance of its own
    mm, deg = pose_error(cam.base_T_cam, truth.base_T_cam)
    assert mm < 0.2 and deg < 0.05
    # an earlier insertkit calibration states its own uncertainty: a prior takes it from the file
    from insertkit.calib.io import save_calibration
    from insertkit.calib.known_intrinsics import load_intrinsics, with_mode

    est = run_calibration(eth_set).calibration
    save_calibration(tmp_path / "earlier.yaml", est)
    k = with_mode(load_intrinsics(tmp_path / "earlier.yaml", "static"), "prior", (640, 480), "static")
    assert k.sigma_from == "the file" and k.sigma[0] == pytest.approx(
        est.covariances["static"].sigmas()["fx"]
    )
    prior = run_calibration(eth_set, known_intrinsics=_truth_intrinsics({"static": truth}, "prior"))
    p = prior.calibration.cameras["static"]
    assert p.fx != truth.fx and abs(p.fx - truth.fx) < 1.0  # estimated, pulled to the prior
    assert prior.calibration.info["intrinsics"]["static"].startswith("prior from the truth (1-sigma f 1")


@pytest.mark.slow
def test_known_intrinsics_against_estimated_on_ten_views(tmp_path):
    """The issue's figure: tool_T_cam error with intrinsics fixed to the truth vs jointly estimated, on the
    same 10 simulated views (3 wrist cameras, 576 x 512). Run: pytest -m slow tests/test_calib_setups.py -s"""
    from insertkit.calib.synth.capture import SimCaptureOptions, capture_sim
    from insertkit.calib.synth.truth import compare, load_truth

    capture_sim(tmp_path / "s", seed=3, options=SimCaptureOptions(n_views=10, scale=0.5))
    truth, _ = load_truth(tmp_path / "s")
    est = compare(run_calibration(tmp_path / "s").calibration.cameras, truth)
    fix = compare(
        run_calibration(tmp_path / "s", known_intrinsics=_truth_intrinsics(truth)).calibration.cameras, truth
    )
    for c in truth:
        print(
            f"{c}: estimated {est[c]['tool_T_cam_err_mm']:.4f} mm {est[c]['tool_T_cam_err_deg']:.4f} deg; "
            f"fixed to truth {fix[c]['tool_T_cam_err_mm']:.4f} mm {fix[c]['tool_T_cam_err_deg']:.4f} deg"
        )
        assert fix[c]["tool_T_cam_err_deg"] < est[c]["tool_T_cam_err_deg"]
        assert fix[c]["tool_T_cam_err_mm"] < 0.05


def test_tuned_charuco_detection_keeps_the_corners_of_a_partly_seen_board(eth_set):
    """Each rendered image cut through the middle of the board (as the image edge cuts a board partly out
    of view): the tuned detector gives more corners than OpenCV's defaults, and they sit where the truth
    projects them."""
    import cv2

    from insertkit.calib.captureset import load_capture_set
    from insertkit.calib.detect import detect_image, make_detector

    cs = load_capture_set(eth_set)
    truth, tool_T_target = load_eye_to_hand_truth(eth_set)
    tuned, default = make_detector(cs.target), make_detector(cs.target, tuned=False)
    n_default, n_tuned, errs = 0, 0, []
    for v in cs.views:
        img = cv2.imread(str(cs.image_path("static", v.id)), cv2.IMREAD_GRAYSCALE)
        _, full = detect_image(img, cs.target, tuned)
        cut = np.ascontiguousarray(img[:, : int(np.median(full[:, 0]))])
        n_default += len(detect_image(cut, cs.target, default)[0])
        ids, pts = detect_image(cut, cs.target, tuned)
        n_tuned += len(ids)
        cam_T_target = inv(truth.base_T_cam) @ v.base_T_tcp @ tool_T_target
        pc = cs.target.corners[ids] @ cam_T_target[:3, :3].T + cam_T_target[:3, 3]
        errs.append(np.linalg.norm(truth.project(pc) - pts, axis=1))
    e = np.concatenate(errs)
    print(f"boards cut in half: {n_default} corners with OpenCV's defaults, {n_tuned} tuned")  # 127, 182
    assert n_tuned >= 1.3 * n_default, (n_default, n_tuned)
    assert np.median(e) < 0.1 and np.percentile(e, 95) < 0.5


def test_partly_hidden_boards_are_used_with_the_tuned_detector(eth_copy):
    """Half the board hidden in every other image: OpenCV's defaults leave some of those views with too
    few corners; the tuned detector's corners keep them, and the result still meets the figures."""
    import cv2

    from insertkit.calib.captureset import load_capture_set
    from insertkit.calib.detect import detect_image, make_detector
    from insertkit.calib.report import build_report, report_text

    cs = load_capture_set(eth_copy)
    for v in cs.views[::2]:
        p = cs.image_path("static", v.id)
        img = cv2.imread(str(p))
        _, full = detect_image(img, cs.target, make_detector(cs.target, tuned=False))
        img[:, int(np.median(full[:, 0])) :] = 110
        cv2.imwrite(str(p), img)
    run = run_calibration(eth_copy)
    counts = run.detections.corner_counts
    rescued = [v for (c, v), (a, b) in counts.items() if a < 12 <= b]
    assert len(rescued) >= 2 and run.detections.skipped == []
    assert run.detections.count("static") == 12
    truth, _ = load_eye_to_hand_truth(eth_copy)
    mm, deg = pose_error(run.calibration.cameras["static"].base_T_cam, truth.base_T_cam)
    assert mm < 0.2 and deg < 0.05  # measured: 0.028 mm, 0.020 deg
    text = report_text(build_report(run))
    assert f"{len(rescued)} image(s) usable only with the tuned detector" in text
    assert all(b == a for a, b in counts.values() if a >= 12)  # the defaults served: their corners kept


def test_distortion_model_chosen_by_held_out_reprojection(eth_set):
    """The renderer has no lens distortion: held out, k3 and the rational model fit the noise and lose,
    though their own fit residual is lower."""
    from insertkit.calib.captureset import load_capture_set
    from insertkit.calib.detect import detect_capture_set
    from insertkit.calib.distortion import choose_distortion

    cs = load_capture_set(eth_set)
    ch = choose_distortion(detect_capture_set(cs).by_camera["static"], cs.image_sizes["static"], folds=3)
    assert ch.winner == "plumb_bob"
    assert ch.fit_rms_px["rational"] <= ch.fit_rms_px["plumb_bob"]
    assert ch.held_out_rms_px["rational"] > ch.fit_rms_px["rational"]


def test_bad_intrinsics_options_are_one_line_and_exit_2(eth_set, tmp_path, capsys):
    ros = {
        "image_width": 640,
        "image_height": 480,
        "camera_matrix": {"rows": 3, "cols": 3, "data": [500.0, 0, 319.5, 0, 500.0, 239.5, 0, 0, 1]},
        "distortion_model": "plumb_bob",
        "distortion_coefficients": {"rows": 1, "cols": 5, "data": [0.0] * 5},
    }
    (tmp_path / "ros.yaml").write_text(yaml.safe_dump(ros))
    run = ["calibrate", "run", str(eth_set), "--out", str(tmp_path / "cell.yaml")]
    for extra, msg in (
        (["--intrinsics", str(tmp_path / "none.yaml")], "no such intrinsics file"),
        (["--intrinsics", f"left={tmp_path / 'ros.yaml'}"], "camera 'left' is not calibrated here"),
        (["--intrinsics", str(tmp_path / "ros.yaml"), "--intrinsics-mode", "prior"], "states no uncertainty"),
        (
            ["--intrinsics", str(tmp_path / "ros.yaml"), "--intrinsics-mode", "guess"],
            "use one of ['fixed', 'prior']",
        ),
    ):
        with pytest.raises(SystemExit) as exc:
            main([*run, *extra])
        err = capsys.readouterr().err
        assert exc.value.code == 2 and msg in err and len(err.strip().splitlines()) == 1, (extra, err)
    assert not any(tmp_path.glob("cell*"))
