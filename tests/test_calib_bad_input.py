"""Every bad-input path of calibration: board not found (skipped and listed), too few views, pose file and
images that disagree, malformed files, an existing output; each a clear error, nothing half-written."""

import shutil

import cv2
import numpy as np
import pytest
import yaml

from insertkit.calib.captureset import load_capture_set
from insertkit.calib.errors import (
    CalibrationFileError,
    CaptureSetError,
    OutputExistsError,
    PoseImageMismatchError,
    TooFewViewsError,
)
from insertkit.calib.io import load_calibration
from insertkit.calib.pipeline import run_calibration
from insertkit.calib.synth.capture import SimCaptureOptions, capture_sim
from insertkit.tools.cli import main


@pytest.fixture(scope="module")
def base_set(tmp_path_factory):
    out = tmp_path_factory.mktemp("bad") / "set"
    capture_sim(out, seed=5, options=SimCaptureOptions(n_views=10, scale=0.5))
    return out


@pytest.fixture
def copy(base_set, tmp_path):
    dst = tmp_path / "set"
    shutil.copytree(base_set, dst)
    return dst


def _blank(path):
    img = cv2.imread(str(path))
    cv2.imwrite(str(path), np.full_like(img, 127))


def test_board_not_found_is_skipped_and_listed(copy, tmp_path, capsys):
    _blank(copy / "images" / "left" / "0003.png")
    _blank(copy / "images" / "right" / "0007.png")
    run = run_calibration(copy)
    skipped = {(s.camera, s.view_id, s.reason) for s in run.detections.skipped}
    assert ("left", "0003", "board not found") in skipped and ("right", "0007", "board not found") in skipped
    assert run.detections.count("left") == 9 and run.detections.count("center") == 10
    main(["calibrate", "run", str(copy), "--out", str(tmp_path / "cell.yaml")])
    out = capsys.readouterr().out
    assert "left/0003: board not found" in out and "right/0007: board not found" in out


def test_too_few_views_names_the_camera_and_the_skipped_images(copy, tmp_path, capsys):
    for i in range(4):
        _blank(copy / "images" / "center" / f"{i:04d}.png")
    with pytest.raises(
        TooFewViewsError,
        match=r"camera 'center': board found in 6 of 10 views, need at least 8.*0000 \(board not found\)",
    ):
        run_calibration(copy)
    with pytest.raises(SystemExit) as exc:
        main(["calibrate", "run", str(copy), "--out", str(tmp_path / "cell.yaml")])
    assert exc.value.code == 2
    assert "camera 'center'" in capsys.readouterr().err
    assert not any(tmp_path.glob("cell*"))  # nothing written, not even the report


def test_too_few_captures(copy):
    with pytest.raises(TooFewViewsError, match="10 capture"):
        run_calibration(copy, min_views=12)


def test_image_without_pose(copy):
    poses = yaml.safe_load((copy / "poses.yaml").read_text())
    poses["poses"] = [p for p in poses["poses"] if p["id"] != "0004"]
    (copy / "poses.yaml").write_text(yaml.safe_dump(poses))
    with pytest.raises(
        PoseImageMismatchError, match=r"camera 'left': image\(s\) 0004 have no entry in poses.yaml"
    ):
        load_capture_set(copy)


def test_pose_without_image(copy):
    (copy / "images" / "right" / "0002.png").unlink()
    with pytest.raises(PoseImageMismatchError, match=r"camera 'right': no image for pose id\(s\) 0002"):
        load_capture_set(copy)


def test_missing_camera_folder(copy):
    shutil.rmtree(copy / "images" / "center")
    with pytest.raises(PoseImageMismatchError, match=r"folder images/center/ is missing"):
        load_capture_set(copy)


def test_malformed_pose_and_files(copy):
    poses = yaml.safe_load((copy / "poses.yaml").read_text())
    poses["poses"][1]["base_T_tcp"]["quat_wxyz"] = [1, 1, 0, 0]
    (copy / "poses.yaml").write_text(yaml.safe_dump(poses))
    with pytest.raises(
        CaptureSetError, match=r"poses\[1\] \(id 0001\).base_T_tcp.quat_wxyz .* not a unit quaternion"
    ):
        load_capture_set(copy)
    (copy / "poses.yaml").unlink()
    with pytest.raises(CaptureSetError, match=r"poses\.yaml: no such file"):
        load_capture_set(copy)
    with pytest.raises(CaptureSetError, match="no such capture-set folder"):
        load_capture_set(copy / "nope")


def test_wrong_image_size_in_the_set(copy):
    p = copy / "images" / "left" / "0001.png"
    cv2.imwrite(str(p), cv2.resize(cv2.imread(str(p)), (100, 80)))
    with pytest.raises(
        CaptureSetError, match=r"0001.png: image is 100x80 but capture.yaml says camera 'left' is 576x512"
    ):
        run_calibration(copy)


def test_calibration_file_errors(tmp_path):
    with pytest.raises(CalibrationFileError, match="no such calibration file"):
        load_calibration(tmp_path / "none.yaml")
    p = tmp_path / "bad.yaml"
    p.write_text("format: something-else\n")
    with pytest.raises(CalibrationFileError, match="expected 'insertkit-calibration/1'"):
        load_calibration(p)
    p.write_text("format: insertkit-calibration/1\ncameras:\n  left: {model: pinhole-k1k2p1p2}\n")
    with pytest.raises(CalibrationFileError, match=r"cameras.left.image_size is missing"):
        load_calibration(p)


def test_a_target_covariance_in_another_order_is_refused(copy, tmp_path):
    """The board pose's 6x6 covariance is read in the order the file states, or refused: x y z first (as
    some tools write) would load position variances as rotation ones."""
    from insertkit.calib.io import POSE_ORDER, save_calibration

    out = save_calibration(tmp_path / "cal.yaml", run_calibration(copy).calibration)
    doc = yaml.safe_load(out.read_text())
    assert doc["base_T_target_covariance"]["order"] == list(POSE_ORDER)
    assert load_calibration(out).base_T_target_cov.shape == (6, 6)
    doc["base_T_target_covariance"]["order"] = ["x", "y", "z", "rx", "ry", "rz"]
    out.write_text(yaml.safe_dump(doc))
    with pytest.raises(CalibrationFileError, match=r"base_T_target_covariance.order must be \['rx'"):
        load_calibration(out)


def test_capture_does_not_overwrite_and_leaves_nothing_half_written(base_set, tmp_path, monkeypatch):
    with pytest.raises(OutputExistsError, match="already exists"):
        capture_sim(base_set, seed=1, options=SimCaptureOptions(n_views=3, scale=0.25))
    from insertkit.calib import captureset

    def boom(self, *a, **k):
        raise RuntimeError("disk full")

    monkeypatch.setattr(captureset.CaptureWriter, "write_meta", boom)
    with pytest.raises(RuntimeError, match="disk full"):
        capture_sim(tmp_path / "new", seed=1, options=SimCaptureOptions(n_views=3, scale=0.25))
    assert list(tmp_path.iterdir()) == []  # neither the folder nor its staging copy


def test_cli_usage_errors(capsys, tmp_path):
    for args, msg in (
        (["calibrate", "capture", "--out", str(tmp_path / "x")], "needs --sim"),
        (["calibrate", "run", str(tmp_path / "missing")], "no such capture-set folder"),
        (["calibrate", "check", str(tmp_path / "none.yaml"), str(tmp_path)], "no such calibration file"),
    ):
        with pytest.raises(SystemExit) as exc:
            main(args)
        assert exc.value.code == 2
        err = capsys.readouterr().err
        assert msg in err and len(err.strip().splitlines()) == 1
