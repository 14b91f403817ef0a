"""The depth ICP refinement (tracker/icp.py) on real rendered workcell depth (half-resolution cameras):
it pulls a perturbed estimate back to the truth, keeps the tracker's estimate with a reason when it has
no usable depth, names the bad config field, and `track diagnose --icp` writes both estimates."""

import json
import math

import numpy as np
import pytest

from insertkit.board.config import random_trial_set
from insertkit.tools.cli import main
from insertkit.tracker.diagnose import pose_errors
from insertkit.tracker.errors import CalibrationMismatchError
from insertkit.tracker.icp import IcpConfig, IcpConfigError, refine_port
from insertkit.tracker.keypoints import port_frames
from insertkit.tracker.scene import placed_components, true_world_T_port
from insertkit.tracker.synth.scenes import make_cell, render_views, standoff_tcp, teleport
from insertkit.tracker.tracker import ComponentEstimate, TrackResult
from insertkit.tracker.validation import ValidationSetError, load_set
from insertkit.transforms import inv, make_T, so3_exp
from tests.conftest import REPO

SET = REPO / "datasets" / "validation" / "standoff_2cm"


def _scene(seed: int):
    trial = random_trial_set(seed, 1).trials[0]
    cell = make_cell(trial, seed=seed, camera_scale=0.5)
    try:
        teleport(cell, standoff_tcp(cell, 0.02))
        views = render_views(cell, depth=True)
        return trial, dict(cell.spec.cameras), views
    finally:
        cell.close()


@pytest.fixture(scope="module", params=[3, 6], ids=["nic_card", "sc_port"])
def scene(request):
    return _scene(request.param)


def _estimate(trial, port_T_est) -> TrackResult:
    """A tracker result whose target port is the true one moved by ``port_T_est`` (in the port frame)."""
    module, port = trial.task.target_module_name, trial.task.port_name
    kind, rail, board_T_c = placed_components(trial.board)[module]
    c_T_p = port_frames()[kind][port]
    world_T_c = trial.board.pose.to_matrix() @ board_T_c @ c_T_p @ port_T_est @ inv(c_T_p)
    comp = ComponentEstimate(module, kind, rail, world_T_c, 0.0, 0.0, np.eye(6) * 1e-8, 20)
    return TrackResult(
        True, 0, None, None, {module: comp}, ("left", "center", "right"), (), 20, 20, 0, 0.3, 0.0
    )


@pytest.mark.requires_open3d
def test_icp_pulls_a_perturbed_estimate_back_to_the_truth(scene):
    trial, cams, views = scene
    module, port = trial.task.target_module_name, trial.task.port_name
    true = true_world_T_port(trial.board, module, port)
    # 0.3 mm and 0.3 deg, ~10x the tracker's p90 (the cage walls are 1 mm thick: from ~0.5 mm off some
    # starts lock one wall off, which the fitness gate refuses; docs/track.md)
    offset = make_T(so3_exp(np.deg2rad(0.3) * np.array([0.0, 0.6, 0.8])), [0.00018, -0.00024, 0.0])
    result = _estimate(trial, offset)
    before = pose_errors(result.port(module, port)[0], true)
    assert before["pos_err_mm"] == pytest.approx(0.3) and before["rot_err_deg"] == pytest.approx(0.3)
    refined, report = refine_port(result, module, port, views.depth, cams, views.world_T_tcp)
    after = pose_errors(refined, true)
    assert report.applied and report.status == "applied" and report.fitness > 0.95, report
    assert after["pos_err_mm"] < before["pos_err_mm"] / 10
    assert after["rot_err_deg"] < before["rot_err_deg"] / 10
    assert report.shift_m == pytest.approx(3e-4, abs=3e-5) and report.latency_s > 0


@pytest.mark.requires_open3d
def test_without_usable_depth_the_estimate_comes_back_unchanged(scene):
    trial, cams, views = scene
    module, port = trial.task.target_module_name, trial.task.port_name
    result = _estimate(trial, make_T(trans=[0.0003, 0.0, 0.0]))
    est, _ = result.port(module, port)
    nan_depth = {n: np.full_like(d, np.nan) for n, d in views.depth.items()}
    for depth, status in ((None, "no_depth"), ({}, "no_depth"), (nan_depth, "few_points")):
        out, report = refine_port(result, module, port, depth, cams, views.world_T_tcp)
        assert np.array_equal(out, est) and not report.applied
        assert report.status == status and report.reason
    # a far-off estimate finds too few matches or too large a correction: the gates keep the estimate
    far = _estimate(trial, make_T(trans=[0.004, 0.0, 0.0]))
    out, report = refine_port(far, module, port, views.depth, cams, views.world_T_tcp)
    assert not report.applied and report.status in ("fitness", "shift", "rotation")
    assert np.array_equal(out, far.port(module, port)[0])
    with pytest.raises(CalibrationMismatchError, match=r"depth for camera\(s\) \['rear'\]"):
        refine_port(result, module, port, {"rear": views.depth["center"]}, cams, views.world_T_tcp)


@pytest.mark.parametrize(
    "field, value",
    [
        ("point_spacing", -0.001),
        ("correspondence", (0.0002, 0.002)),
        ("correspondence", ()),
        ("iterations", 0),
        ("min_fitness", 1.5),
        ("max_shift", math.nan),
        ("clearance", -1.0),
    ],
)
def test_bad_config_field_is_named(field, value):
    with pytest.raises(IcpConfigError, match=rf"IcpConfig\.{field} = "):
        IcpConfig(**{field: value})


def test_validation_set_depth_noise(tmp_path):
    assert load_set(SET).depth_noise_sigma_m == 0.0
    text = (SET / "set.yaml").read_text()
    (tmp_path / "set.yaml").write_text(text + "depth_noise_sigma_m: -0.001\n")
    with pytest.raises(ValidationSetError, match="depth_noise_sigma_m"):
        load_set(tmp_path)


@pytest.mark.requires_open3d
def test_diagnose_icp_keeps_both_estimates(tmp_path, capsys):
    out = tmp_path / "icp.json"
    args = ["--n", "1", "--frames", "1", "--seed", "3", "--detector", "oracle", "--icp", "--json", str(out)]
    main(["track", "diagnose", "--set", str(SET), *args])
    assert "+ ICP median" in capsys.readouterr().out
    d = json.loads(out.read_text())
    c = d["configs"][0]
    assert set(c["est_world_T_port"]) == set(c["icp"]["est_world_T_port"]) == {"xyz", "quat_wxyz"}
    assert c["icp"]["report"]["status"] == "applied" and len(c["icp"]["latency_ms"]) == 1
    assert d["summary_icp"]["status"] == {"applied": 1} and d["icp"]["correspondence"]
    assert c["icp"]["pos_err_mm"] < c["pos_err_mm"]
    with pytest.raises(SystemExit) as exc:
        main(["track", "diagnose", "--set", str(SET), "--n", "1", "--depth-noise-mm", "0.1"])
    assert exc.value.code == 2
