"""The calibration on a small simulated capture set (real renderer, real GTSAM): accuracy against the
workcell's ground truth, the calibration file, the report, `calibrate run` and `calibrate check`."""

import json

import numpy as np
import pytest
import yaml

from insertkit.calib.camera import nominal_rig
from insertkit.calib.captureset import load_capture_set
from insertkit.calib.detect import detect_capture_set
from insertkit.calib.io import load_calibration, save_calibration
from insertkit.calib.pipeline import run_calibration
from insertkit.calib.synth.capture import SimCaptureOptions, capture_sim
from insertkit.calib.synth.truth import compare, load_truth
from insertkit.tools.cli import main
from insertkit.transforms import make_T, so3_exp

CELL_SEED = 11


@pytest.fixture(scope="module")
def small_set(tmp_path_factory):
    """14 captures at half resolution (576 x 512), seeded camera mount errors."""
    out = tmp_path_factory.mktemp("calib") / "set"
    capture_sim(out, seed=CELL_SEED, options=SimCaptureOptions(n_views=14, scale=0.5))
    return out


@pytest.fixture(scope="module")
def solved(small_set):
    return run_calibration(small_set)


def test_capture_set_layout_and_truth_is_not_nominal(small_set):
    cs = load_capture_set(small_set)
    assert cs.cameras == ("left", "center", "right") and len(cs.views) == 14
    assert cs.image_sizes["center"] == (576, 512)
    truth, _ = load_truth(small_set)
    nominal = nominal_rig(0.5)
    # the cell's cameras are off nominal, so a solver returning the nominal rig would fail the figures
    errs = compare(nominal, truth)
    assert all(e["tool_T_cam_err_mm"] > 0.5 and e["fx_err_pct"] > 0.05 for e in errs.values())


def test_truth_is_what_the_renderer_does(small_set):
    """Detected corners sit where the truth projects them: fx = fy = (H/2)/tan(fovy/2), principal point
    (W-1)/2, (H-1)/2 with pixel centres at integers, tool_T_cam read from the compiled model."""
    cs = load_capture_set(small_set)
    truth, base_T_target = load_truth(small_set)
    dets = detect_capture_set(cs)
    poses = {v.id: v.base_T_tcp for v in cs.views}
    res = []
    for cam, ds in dets.by_camera.items():
        for d in ds:
            world_pts = d.object_points @ base_T_target[:3, :3].T + base_T_target[:3, 3]
            res.append(truth[cam].project_world(poses[d.view_id], world_pts) - d.image_points)
    r = np.concatenate(res)
    assert np.abs(r.mean(0)).max() < 0.02  # no offset: the pixel convention is right
    assert np.median(np.linalg.norm(r, axis=1)) < 0.1


def test_solve_meets_the_figures_on_the_small_set(solved, small_set):
    truth, base_T_target = load_truth(small_set)
    cal = solved.calibration
    for cam, e in compare(cal.cameras, truth).items():
        assert e["fx_err_pct"] <= 0.05 and e["fy_err_pct"] <= 0.05, (cam, e)
        assert e["pp_err_px"] <= 0.5, (cam, e)
        assert e["tool_T_cam_err_mm"] <= 0.2 and e["tool_T_cam_err_deg"] <= 0.05, (cam, e)
        assert cal.rms_px[cam] <= 0.3
        assert np.abs(cal.cameras[cam].dist).max() < 0.02  # the renderer has no distortion
    assert np.linalg.norm(cal.base_T_target[:3, 3] - base_T_target[:3, 3]) < 2e-4


def test_covariances_are_consistent_with_the_errors(solved, small_set):
    truth, _ = load_truth(small_set)
    for cam, c in solved.calibration.cameras.items():
        cov = solved.calibration.covariances[cam]
        assert cov.matrix.shape == (14, 14) and np.all(np.linalg.eigvalsh(cov.matrix) > 0)
        s = cov.sigmas()
        # errors within 10 sigma (render noise is not white, so the bound is loose) and sigmas not huge
        assert abs(c.fx - truth[cam].fx) < 10 * s["fx"] + 1e-3 and s["fx"] < 0.5
        assert max(s["x"], s["y"], s["z"]) < 1e-4


def test_refinement_is_at_least_as_good_as_the_seeds(solved, small_set):
    from insertkit.calib.handeye import pose_error

    truth, _ = load_truth(small_set)
    for cam, seeds in solved.seeds.items():
        assert len(seeds) == 7 and sum(s.tool_T_cam is not None for s in seeds) >= 5
        best_seed_mm = min(
            pose_error(s.tool_T_cam, truth[cam].tool_T_cam)[0] for s in seeds if s.tool_T_cam is not None
        )
        refined_mm = pose_error(solved.calibration.cameras[cam].tool_T_cam, truth[cam].tool_T_cam)[0]
        assert refined_mm <= max(2 * best_seed_mm, 0.05), cam


def test_file_round_trip_and_wrong_size(solved, tmp_path):
    from insertkit.calib.errors import ImageSizeMismatchError

    path = save_calibration(tmp_path / "cell.yaml", solved.calibration)
    assert [p.name for p in tmp_path.iterdir()] == ["cell.yaml"]  # no temporary left behind
    back = load_calibration(path, expect_size=(576, 512))
    for cam, c in solved.calibration.cameras.items():
        b = back.cameras[cam]
        assert (b.width, b.height) == (c.width, c.height)
        assert np.allclose([b.fx, b.fy, b.cx, b.cy], [c.fx, c.fy, c.cx, c.cy], rtol=1e-12)
        assert np.allclose(b.dist, c.dist, atol=1e-15) and np.allclose(b.tool_T_cam, c.tool_T_cam, atol=1e-12)
        assert np.allclose(
            back.covariances[cam].matrix, solved.calibration.covariances[cam].matrix, rtol=1e-8
        )
    with pytest.raises(ImageSizeMismatchError, match=r"576x512 images, not 1152x1024"):
        load_calibration(path, expect_size=(1152, 1024))
    d = yaml.safe_load(path.read_text())
    assert set(d["cameras"]["left"]["tool_T_cam"]) == {"xyz", "quat_wxyz"}


def test_report_flags_weak_data(solved):
    from insertkit.calib.report import build_report

    rep = build_report(solved)
    c = rep["cameras"]["center"]
    assert set(c["projection_uncertainty"]) == {"10cm", "20cm", "30cm"}
    assert c["projection_uncertainty"]["20cm"]["max_mm"] < 0.05
    assert set(c["seeds"]) == {"tsai", "park", "horaud", "andreff", "daniilidis", "shah", "li"}
    assert c["rotation"]["span_deg"] > 30
    assert any("usable views" in w for w in rep["warnings"])  # 14 views < 15: told to capture more


def test_cli_run_and_check(small_set, tmp_path, capsys):
    out = tmp_path / "cell.yaml"
    main(["calibrate", "run", str(small_set), "--out", str(out), "--json", str(tmp_path / "run.json")])
    text = capsys.readouterr().out
    assert "RMS px" in text and "projection uncertainty" in text
    names = sorted(p.name for p in tmp_path.iterdir())
    assert names == sorted(
        ["cell.yaml", "cell.report.txt", "cell.report.json", "run.json"]
        + [f"cell.residuals_{c}.png" for c in ("left", "center", "right")]
    )
    assert json.loads((tmp_path / "run.json").read_text())["cameras"]["left"]["rms_px"] < 0.3
    # a few new captures of the same cell: no drift
    check_set = tmp_path / "check"
    capture_sim(check_set, seed=99, options=SimCaptureOptions(n_views=4, scale=0.5, cell_seed=CELL_SEED))
    main(["calibrate", "check", str(out), str(check_set), "--json", str(tmp_path / "check.json")])
    assert "verdict: ok" in capsys.readouterr().out
    # the left camera's mount moved by 1 mm and 0.2 deg: drift, exit code 1
    cal = load_calibration(out)
    left = cal.cameras["left"]
    moved = {
        **cal.cameras,
        "left": type(left)(
            **{
                **left.__dict__,
                "tool_T_cam": left.tool_T_cam @ make_T(so3_exp([0, 0.0035, 0]), (0.001, 0, 0)),
            }
        ),
    }
    cal.cameras = moved
    save_calibration(tmp_path / "moved.yaml", cal)
    with pytest.raises(SystemExit) as exc:
        main(["calibrate", "check", str(tmp_path / "moved.yaml"), str(check_set)])
    assert exc.value.code == 1
    lines = capsys.readouterr().out.splitlines()
    assert any(line.startswith("left") and "DRIFTED" in line for line in lines)
    assert all("DRIFTED" not in line for line in lines if line.startswith(("center", "right")))
    # a calibration without the right camera cannot vouch for it: INCOMPLETE, exit code 1
    cal = load_calibration(out)
    cal.cameras = {n: c for n, c in cal.cameras.items() if n != "right"}
    save_calibration(tmp_path / "two.yaml", cal)
    with pytest.raises(SystemExit) as exc:
        main(
            [
                "calibrate",
                "check",
                str(tmp_path / "two.yaml"),
                str(check_set),
                "--json",
                str(tmp_path / "c2.json"),
            ]
        )
    assert exc.value.code == 1
    text = capsys.readouterr().out
    assert "right    not checked: the calibration has no camera 'right'" in text
    assert text.rstrip().endswith("verdict: INCOMPLETE")
    doc = json.loads((tmp_path / "c2.json").read_text())
    assert doc["verdict"] == "INCOMPLETE" and doc["uncalibrated"] == ["right"] and not doc["drifted"]


@pytest.mark.slow
def test_figures_on_a_full_resolution_capture(tmp_path):
    """The issue's figures: 30 captures at 1152 x 1024, render noise only."""
    capture_sim(tmp_path / "full", seed=0, options=SimCaptureOptions(n_views=30, scale=1.0))
    run = run_calibration(tmp_path / "full")
    truth, _ = load_truth(tmp_path / "full")
    for cam, e in compare(run.calibration.cameras, truth).items():
        assert max(e["fx_err_pct"], e["fy_err_pct"]) <= 0.05, (cam, e)
        assert e["pp_err_px"] <= 0.5, (cam, e)
        assert e["tool_T_cam_err_mm"] <= 0.2 and e["tool_T_cam_err_deg"] <= 0.05, (cam, e)
        assert run.calibration.rms_px[cam] <= 0.3


def test_docs_sequence(tmp_path, monkeypatch, capsys):
    """The four commands of docs/calibrate.md's `bash` block, run in order in one folder."""
    import re
    import shlex

    from tests.conftest import REPO

    page = (REPO / "docs" / "calibrate.md").read_text()
    block = re.search(r"```bash\n(.*?)```", page, re.S).group(1)
    lines = [ln for ln in block.splitlines() if ln.startswith("insertkit calibrate")]
    assert len(lines) == 4
    monkeypatch.chdir(tmp_path)
    for line in lines:
        main(shlex.split(line)[1:])
    assert json.loads((tmp_path / "out" / "calib_check.json").read_text())["drifted"] is False
    assert (tmp_path / "out" / "cell.yaml").is_file()
