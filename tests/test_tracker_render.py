"""The tracker on real rendered workcell images (small): the oracle's depth-tested visibility, the
diagnostics command end to end, the calibration checks, and the CLI's one-line errors."""

import json

import numpy as np
import pytest

from insertkit.board.config import random_trial_set
from insertkit.calib.camera import nominal_rig
from insertkit.calib.io import Calibration, save_calibration
from insertkit.tools.cli import main
from insertkit.tracker.calibration import tracker_cameras
from insertkit.tracker.errors import CalibrationMismatchError
from insertkit.tracker.oracle import OracleConfig, OracleDetector, visible_projection
from insertkit.tracker.scene import scene_keypoints
from insertkit.tracker.synth.scenes import make_cell, render_views, standoff_tcp, teleport
from insertkit.tracker.tracker import Tracker
from tests.conftest import REPO

SET = str(REPO / "datasets" / "validation" / "standoff_2cm")


@pytest.fixture(scope="module")
def standoff_scene():
    trial = random_trial_set(3, 1).trials[0]
    cell = make_cell(trial, seed=3, camera_scale=0.25)
    teleport(cell, standoff_tcp(cell, 0.02))
    views = render_views(cell, depth=True)
    yield trial, cell, views
    cell.close()


def test_oracle_drops_keypoints_hidden_behind_geometry(standoff_scene):
    trial, cell, views = standoff_scene
    scene = scene_keypoints(trial.board)
    hidden = seen = 0
    for name, cam in cell.spec.cameras.items():
        uv, in_fov = visible_projection(cam, views.world_T_tcp, scene.world_p)
        uv, vis = visible_projection(cam, views.world_T_tcp, scene.world_p, views.depth[name])
        hidden += int((in_fov & ~vis).sum())
        seen += int(vis.sum())
        # a reported keypoint lies on the rendered surface: its depth matches the depth image nearby
        from insertkit.transforms import inv, transform_points

        z = transform_points(inv(views.world_T_tcp @ cam.tool_T_cam), scene.world_p[vis])[:, 2]
        d = views.depth[name]
        u = np.clip(np.rint(uv[vis, 0]).astype(int), 0, d.shape[1] - 1)
        v = np.clip(np.rint(uv[vis, 1]).astype(int), 0, d.shape[0] - 1)
        near = [d[max(0, b - 1) : b + 2, max(0, a - 1) : a + 2].max() for a, b in zip(u, v, strict=True)]
        assert np.all(np.asarray(near) >= z - 0.0021)
    assert seen > 30 and hidden > 10  # the standoff view does hide parts of the cards behind others
    det = OracleDetector(cell.spec.cameras, OracleConfig(sigma_px=0.3)).detect(
        trial.board, views.world_T_tcp, np.random.default_rng(0), views.depth
    )
    assert sum(len(d) for d in det.values()) == seen


def test_tracker_on_rendered_standoff_views(standoff_scene):
    trial, cell, views = standoff_scene
    cams = cell.spec.cameras
    det = OracleDetector(cams, OracleConfig(sigma_px=0.3)).detect(
        trial.board, views.world_T_tcp, np.random.default_rng(1), views.depth
    )
    r = Tracker(cams).update(det, views.world_T_tcp)
    est, _ = r.port(trial.task.target_module_name, trial.task.port_name)
    true = cell.port().world_T_port
    assert np.linalg.norm(est[:3, 3] - true[:3, 3]) < 3e-4  # 0.25-scale cameras: ~1 mm per pixel
    with pytest.raises(
        CalibrationMismatchError, match="image is 288x256 but the calibration is for 1152x1024"
    ):
        Tracker(nominal_rig(1.0), detector=object()).update(views.rgb, views.world_T_tcp)


def test_diagnose_cli_writes_poses_and_plots(tmp_path):
    out = tmp_path / "d.json"
    main(
        [
            "track",
            "diagnose",
            "--set",
            SET,
            "--n",
            "2",
            "--frames",
            "2",
            "--seed",
            "7",
            "--detector",
            "oracle",
            "--json",
            str(out),
            "--plots",
            str(tmp_path / "plots"),
        ]
    )
    d = json.loads(out.read_text())
    assert d["n"] == 2 and len(d["configs"]) == 2 and d["summary"]["wrong_port"] == 0
    for c in d["configs"]:
        assert set(c["est_world_T_port"]) == {"xyz", "quat_wxyz"} and set(c["true_world_T_port"]) == {
            "xyz",
            "quat_wxyz",
        }
        e = np.linalg.norm(np.subtract(c["est_world_T_port"]["xyz"], c["true_world_T_port"]["xyz"])) * 1e3
        assert e == pytest.approx(c["pos_err_mm"], abs=1e-9) and e < 0.1
        assert len(c["latency_ms"]) == 2
    assert (tmp_path / "plots" / "errors.png").stat().st_size > 10_000
    assert (tmp_path / "plots" / "overlay.png").stat().st_size > 10_000


def test_calibration_for_other_cameras_or_sizes_is_a_clear_error(tmp_path):
    half = nominal_rig(0.5)
    save_calibration(tmp_path / "half.yaml", Calibration(half, {}))
    with pytest.raises(Exception, match="576x512 images, not 1152x1024"):
        tracker_cameras(tmp_path / "half.yaml", expect_size=(1152, 1024))
    other = {f"cam{i}": c for i, c in enumerate(nominal_rig(1.0).values())}
    save_calibration(tmp_path / "other.yaml", Calibration(other, {}))
    with pytest.raises(
        CalibrationMismatchError, match=r"no calibration for camera\(s\) \['left', 'center', 'right'\]"
    ):
        tracker_cameras(tmp_path / "other.yaml", expect_size=(1152, 1024))


@pytest.mark.parametrize(
    "args, message",
    [
        (["--set", "nowhere"], "--set nowhere: no such path and no packaged validation-set of that name"),
        (["--detector", "magic"], "--detector 'magic'"),
        (["--drop-camera", "rear", "--detector", "oracle"], "--drop-camera 'rear'"),
        (["--calibration", "CAL", "--detector", "oracle"], "576x512 images, not 1152x1024"),
    ],
)
def test_diagnose_bad_input_is_one_line_and_exit_2(args, message, tmp_path, capsys):
    save_calibration(tmp_path / "half.yaml", Calibration(nominal_rig(0.5), {}))
    args = [a.replace("CAL", str(tmp_path / "half.yaml")) for a in args]
    if "--set" not in args:
        args = ["--set", SET, *args]
    with pytest.raises(SystemExit) as exc:
        main(["track", "diagnose", "--n", "1", *args])
    assert exc.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and message in err[0]
