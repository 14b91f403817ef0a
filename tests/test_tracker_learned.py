"""The committed learned detector (tracker/weights) on rendered standoff views: it finds the target port's
keypoints, the fine pass is sub-pixel-ish, and the tracker fed with images finds the target. Skipped only
when the weights are absent (a fresh clone before `insertkit track train-keypoints --export`)."""

import json

import numpy as np
import pytest

from insertkit.board.config import random_trial_set
from insertkit.tracker.errors import CheckpointError
from insertkit.tracker.learned import (
    BIAS_FILE,
    HEAD_FILE,
    TRUNK_FILE,
    WEIGHTS_DIR,
    LearnedConfig,
    LearnedDetector,
    focus_groups,
    load_fine_bias,
    load_net,
)
from insertkit.tracker.oracle import visible_projection
from insertkit.tracker.scene import placed_components, scene_keypoints
from insertkit.tracker.synth.scenes import make_cell, render_views, standoff_tcp, teleport
from insertkit.tracker.tracker import Tracker

pytestmark = pytest.mark.skipif(
    not (WEIGHTS_DIR / TRUNK_FILE).exists() or not (WEIGHTS_DIR / HEAD_FILE).exists(),
    reason="no trained detector in tracker/weights",
)


@pytest.fixture(scope="module")
def scene():
    trial = random_trial_set(41, 1, "sfp").trials[0]
    cell = make_cell(trial, seed=41)
    world_T_tcp = teleport(cell, standoff_tcp(cell, 0.02))
    views = render_views(cell, depth=True)
    yield trial, cell, world_T_tcp, views
    cell.close()


def test_weights_are_commit_sized():
    total = (WEIGHTS_DIR / TRUNK_FILE).stat().st_size + (WEIGHTS_DIR / HEAD_FILE).stat().st_size
    assert total < 20e6


def test_coarse_and_fine_passes_find_the_target_keypoints(scene):
    trial, cell, world_T_tcp, views = scene
    cams = cell.spec.cameras
    det = LearnedDetector(cams)
    module, port = trial.task.target_module_name, trial.task.port_name
    sk = scene_keypoints(trial.board)
    focus = {int(t) for g in focus_groups(module, port) for t in g}
    from insertkit.tracker.keypoints import type_index

    idx = type_index()
    comp = trial.board.pose.to_matrix() @ placed_components(trial.board)[module][2]
    windows = det.fine_windows(world_T_tcp, comp, module, port)
    assert len(windows) == 3 and all(len(w) == 2 for w in windows.values())
    coarse, fine = det.coarse(views.rgb), det.fine(views.rgb, windows)
    errs_c, errs_f = [], []
    for name, cam in cams.items():
        uv, vis = visible_projection(cam, world_T_tcp, sk.world_p, views.depth[name])
        for k in np.flatnonzero(vis):
            if sk.instances[k] != module or idx[sk.names[k]].index not in focus:
                continue
            for d, errs in ((coarse[name], errs_c), (fine[name], errs_f)):
                m = np.array([n == sk.names[k] for n in d.names], bool)
                if m.any():
                    errs.append(np.min(np.linalg.norm(d.uv[m] - uv[k], axis=1)))
    assert len(errs_c) >= 12 and len(errs_f) >= 12
    assert np.median(errs_c) < 12.0  # 1/8 resolution: ~1.5 px there
    assert np.median(errs_f) < 1.0


def test_tracker_on_images_finds_the_target(scene):
    trial, cell, world_T_tcp, views = scene
    cams = cell.spec.cameras
    trk = Tracker(cams, detector=LearnedDetector(cams))
    trk.set_focus(trial.task.target_module_name, trial.task.port_name)
    for _ in range(3):
        r = trk.update(views.rgb, world_T_tcp)
    est, cov = r.port(trial.task.target_module_name, trial.task.port_name)
    true = cell.port().world_T_port
    assert np.linalg.norm(est[:3, 3] - true[:3, 3]) < 3e-4
    assert np.all(np.isfinite(cov))


def test_committed_bias_table_loads_matches_the_weights_and_is_applied(scene):
    trial, cell, world_T_tcp, views = scene
    cams = cell.spec.cameras
    table = load_fine_bias(WEIGHTS_DIR / BIAS_FILE)
    assert set(table.table) == set(cams) and all(len(t) >= 20 for t in table.table.values())
    net = load_net()
    assert table.weights_sha256 == net.weights_sha256
    det = LearnedDetector(cams, net=net)  # the provenance load_net attaches picks the table up
    raw = LearnedDetector(cams, net=load_net(), config=LearnedConfig(fine_bias=False))
    assert det.bias is not None and raw.bias is None
    module, port = trial.task.target_module_name, trial.task.port_name
    comp = trial.board.pose.to_matrix() @ placed_components(trial.board)[module][2]
    windows = det.fine_windows(world_T_tcp, comp, module, port, with_groups=True)
    got, want = det.fine(views.rgb, windows), raw.fine(views.rgb, windows)
    moved = 0
    for name in cams:
        assert got[name].names == want[name].names
        off, rms = table.offsets(name, want[name].names)
        np.testing.assert_allclose(got[name].uv, want[name].uv - off, atol=1e-9)
        moved += int(np.any(off != 0, axis=1).sum())
        known = np.isfinite(rms)
        c = det.config
        sig = np.maximum(c.sigma_fine_table_scale * rms[known], c.sigma_fine_min_px)
        np.testing.assert_allclose(got[name].sigma_px[known], sig)
        assert np.all(want[name].sigma_px == c.sigma_fine_px)
    assert moved >= 12


def test_missing_or_foreign_bias_table_warns_and_falls_back_and_a_broken_one_raises(scene, tmp_path):
    cams = scene[1].spec.cameras
    net = load_net()
    with pytest.warns(UserWarning, match="no fine-pass bias table.*benchmarks/tracker.py --fine-bias"):
        det = LearnedDetector(cams, net=net, fine_bias=tmp_path / "absent.json")
    assert det.bias is None
    blob = json.loads((WEIGHTS_DIR / BIAS_FILE).read_text())
    blob["weights_sha256"] = "0" * 64
    (tmp_path / "other.json").write_text(json.dumps(blob))
    with pytest.warns(UserWarning, match="measured with other weights"):
        assert LearnedDetector(cams, net=net, fine_bias=tmp_path / "other.json").bias is None
    (tmp_path / "broken.json").write_text('{"format": "something else"}')
    with pytest.raises(CheckpointError, match="not a fine-pass bias table"):
        LearnedDetector(cams, net=net, fine_bias=tmp_path / "broken.json")
