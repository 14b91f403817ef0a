"""A mixed capture set (calib/synth/mixed.py): the three wrist cameras and a static camera in one set with
`setup` per camera, solved end to end by `calibrate run`; each camera is written under its own pose name
and checked against the truth."""

import json

import pytest
import yaml

from insertkit.calib.handeye import pose_error
from insertkit.calib.io import load_calibration
from insertkit.calib.synth.capture import SimCaptureOptions
from insertkit.calib.synth.eye_to_hand import EyeToHandOptions, load_eye_to_hand_truth
from insertkit.calib.synth.mixed import MixedCaptureOptions, capture_mixed
from insertkit.calib.synth.truth import compare, load_truth
from insertkit.tools.cli import main


@pytest.fixture(scope="module")
def mixed_set(tmp_path_factory):
    opt = MixedCaptureOptions(
        wrist=SimCaptureOptions(n_views=10, scale=0.5), static=EyeToHandOptions(n_views=10)
    )
    return capture_mixed(tmp_path_factory.mktemp("mixed") / "set", seed=0, options=opt)


def test_mixed_set_is_solved_and_each_camera_written_under_its_name(mixed_set, tmp_path, capsys):
    out, js = tmp_path / "cell.yaml", tmp_path / "r.json"
    main(["calibrate", "run", str(mixed_set), "--out", str(out), "--json", str(js), "--no-report"])
    text = capsys.readouterr().out
    assert "static   eye_to_hand" in text and "center   eye_in_hand" in text
    d = yaml.safe_load(out.read_text())
    for c in ("left", "center", "right"):
        assert "tool_T_cam" in d["cameras"][c] and "base_T_cam" not in d["cameras"][c]
    assert "base_T_cam" in d["cameras"]["static"] and "tool_T_cam" not in d["cameras"]["static"]
    assert "base_T_target" in d and "tool_T_target" in d  # each group's own target pose
    rep = json.loads(js.read_text())
    assert rep["refinement"]["converged"]
    for c, r in rep["cameras"].items():
        # each camera saw the target in its own session only: the other session's 10 frames are skipped
        assert r["views_used"] == 10 and len(r["views_skipped"]) == 10, c
        other = "s" if c != "static" else "w"
        assert all(s["view"].startswith(other) for s in r["views_skipped"])
    cal = load_calibration(out)
    wrist_truth, base_T_target = load_truth(mixed_set / "truth" / "eye_in_hand")
    errs = compare({c: cal.cameras[c] for c in wrist_truth}, wrist_truth)
    static_truth, tool_T_target = load_eye_to_hand_truth(mixed_set / "truth" / "eye_to_hand")
    s_mm, s_deg = pose_error(cal.cameras["static"].base_T_cam, static_truth.base_T_cam)
    for c, e in errs.items():  # the figures docs/calibrate.md quotes (`pytest tests/test_calib_mixed.py -s`)
        print(
            f"{c}: tool_T_cam {e['tool_T_cam_err_mm']:.3f} mm {e['tool_T_cam_err_deg']:.3f} deg, fx {e['fx_err_pct']:.3f} %"
        )
    print(
        f"static: base_T_cam {s_mm:.3f} mm {s_deg:.3f} deg, fx {100 * abs(cal.cameras['static'].fx / static_truth.fx - 1):.3f} %"
    )
    for c, e in errs.items():
        assert e["tool_T_cam_err_mm"] < 0.2 and e["tool_T_cam_err_deg"] < 0.1, (c, e)
        assert e["fx_err_pct"] < 0.05, (c, e)
    mm, deg = pose_error(cal.base_T_target, base_T_target)
    assert mm < 0.2 and deg < 0.05
    assert s_mm < 0.2 and s_deg < 0.05, (s_mm, s_deg)
    mm, deg = pose_error(cal.tool_T_target, tool_T_target)
    assert mm < 0.2 and deg < 0.05
    # the drift check takes both groups: each re-solves its own target and frees its own mounts
    main(["calibrate", "check", str(out), str(mixed_set), "--json", str(tmp_path / "check.json")])
    chk = json.loads((tmp_path / "check.json").read_text())
    assert chk["verdict"] == "ok" and sorted(chk["cameras"]) == ["center", "left", "right", "static"]
    assert all(c["views"] == 10 and c["shift_mm"] < 0.05 for c in chk["cameras"].values()), chk["cameras"]
