"""The staged pipeline's failure starts (`--start s1|s2`, `episodes/starts.py`): the start is really
applied, read back from the simulator's truth, and the records and the summary say which start ran."""

import json

import numpy as np
import pytest

from insertkit.episodes.staged import StagedConfig, StagedPolicy
from insertkit.geometry_ctrl.standoff import axis_offset
from insertkit.lastmile import registry
from insertkit.sim.workcell import Workcell
from insertkit.tools.cli import main
from insertkit.transforms import inv, so3_log


class Probe:
    """A last-mile policy that records its handoff and the true tip when it takes over, and holds still."""

    name = "probe"
    seen: list = []  # noqa: RUF012

    def reset(self, task, handoff):
        Probe.seen.append(handoff)

    def act(self, obs):
        return np.zeros(6)


@pytest.fixture
def probe(monkeypatch):
    monkeypatch.setitem(registry.BUILTIN, "probe", "tests.test_staged_starts:Probe")
    Probe.seen = []
    return Probe


def _run(trial, start, seed, **kw):
    cfg = StagedConfig(lastmile="probe", start=start, time_cap=0.05, **kw)
    policy, cell = StagedPolicy(cfg), Workcell(trial, seed=seed)
    grasp_before = cell.tcp_T_tip_true.copy()
    assert policy.insert(cell) is True
    return policy, cell, grasp_before


def test_s1_presses_the_tip_on_the_face_1_to_3_mm_off_the_true_axis(probe, sample_trials):
    trial = sample_trials.trials[0]  # SFP: a flat face around the mouth
    policy, cell, _ = _run(trial, "s1", seed=5, estimator="noisy", plug_pose="nominal")
    start = policy.diagnostics["start"]
    # The truth, read at the handoff by the record and again here (the probe held still since).
    o = axis_offset(cell.world_T_tip(), cell.port().world_T_port, cell.entrance_depth())
    assert 1.0 <= o.lateral_norm * 1e3 <= 3.0
    assert o.lateral_norm * 1e3 == pytest.approx(start["drawn_lateral_mm"], abs=0.3)
    assert start["tip_lateral_mm"] == pytest.approx(o.lateral_norm * 1e3, abs=0.05)
    assert abs(o.standoff) < 0.5e-3  # on the face, not in the mouth
    assert start["force_n"] > 2.0  # pressed in hard contact (tared before the press)
    assert cell.event is None and "start" in cell.stage_times
    # The handoff believes the tip is on the axis, pressed 5 mm past the mouth plane.
    (handoff,) = probe.seen
    assert handoff.standoff == pytest.approx(-0.005)
    tip_believed = handoff.world_T_tcp @ handoff.tcp_T_tip
    believed = axis_offset(tip_believed, handoff.world_T_port, cell.entrance_depth())
    assert believed.lateral_norm < 1e-9 and believed.standoff == pytest.approx(-0.005)
    cell.close()


def test_s2_tilts_the_plug_in_the_grasp_after_the_in_hand_estimate(probe, sample_trials):
    trial = sample_trials.trials[2]
    policy, cell, grasp_before = _run(trial, "s2", seed=6, estimator="truth", plug_pose="truth")
    start = policy.diagnostics["start"]
    # The true grasp turned about the tip by the drawn 3-6 deg; the tip itself did not move in the hand.
    turn = inv(grasp_before) @ cell.tcp_T_tip_true
    tilt_deg = np.rad2deg(np.linalg.norm(so3_log(turn[:3, :3])))
    assert 3.0 <= tilt_deg <= 6.0 and tilt_deg == pytest.approx(start["drawn_tilt_deg"], abs=1e-6)
    assert np.linalg.norm(turn[:3, 3]) < 1e-9
    # The plug body in the simulator moved with it: the true tip's axis is off the port axis by the tilt.
    assert start["tip_axis_angle_deg"] == pytest.approx(tilt_deg, abs=0.5)
    # The in-hand estimate (here the truth, taken before the slip) does not know it.
    (handoff,) = probe.seen
    assert np.allclose(handoff.tcp_T_tip, grasp_before)
    assert policy.diagnostics["plug_estimate"]["rot_err_deg"] == pytest.approx(tilt_deg, abs=1e-3)
    assert handoff.standoff == 0.04
    cell.close()


def test_the_start_is_seeded_by_the_trial_and_nominal_runs_have_none(probe, sample_trials):
    trial = sample_trials.trials[1]
    draws = []
    for seed in (8, 8, 9):
        policy, cell, _ = _run(trial, "s2", seed, estimator="truth", plug_pose="truth")
        draws.append(policy.diagnostics["start"]["drawn_tilt_deg"])
        cell.close()
    assert draws[0] == draws[1] != draws[2]
    policy, cell, _ = _run(trial, "nominal", 8, estimator="truth", plug_pose="truth")
    assert "start" not in policy.diagnostics and "start" not in cell.stage_times
    cell.close()
    with pytest.raises(ValueError, match=r"StagedConfig\.start"):
        StagedConfig(start="s3")


def test_cli_start_is_in_the_json_and_the_title_and_bad_ones_exit_2(tmp_path, capsys):
    out = tmp_path / "s2.json"
    args = ["episode", "--policy", "search", "--trials", "1", "--plug", "sc", "--seed", "2"]
    main([*args, "--estimator", "noisy", "--start", "s2", "--json", str(out)])
    doc = json.loads(out.read_text())
    assert doc["pipeline"]["start"] == "s2"
    (rec,) = doc["records"]
    assert rec["staged"]["start"]["name"] == "s2" and rec["staged"]["pipeline"]["start"] == "s2"
    assert 3.0 <= rec["staged"]["start"]["drawn_tilt_deg"] <= 6.0
    assert "start s2" in capsys.readouterr().out
    for bad, needle in ((["--start", "s3"], "--start 's3'"), (["--start", "s1"], "--start")):
        policy = ["--policy", "teacher"] if bad[1] == "s1" else []
        with pytest.raises(SystemExit) as exc:
            main([*args, *policy, *bad])
        err = capsys.readouterr().err.strip()
        assert exc.value.code == 2 and needle in err and "\n" not in err
