"""Scored episodes end to end on the real workcell: the teacher seats, a 2 mm straight descent jams,
a wrong port scores -12, parallel runs equal serial ones, and the CLI writes what it promises."""

import json
import subprocess
import sys

import numpy as np
import pytest

from insertkit.episodes.record import tier3_from_record
from insertkit.episodes.runner import RunOptions, run_batch, run_episode
from insertkit.geometry_ctrl.teacher import PrivilegedTeacher, TeacherConfig
from insertkit.tools.cli import main


@pytest.mark.parametrize("index", [0, 2])  # an SFP and the SC trial of the engine's sample
def test_teacher_seats_sample_trials(sample_trials, index):
    rec = run_episode(sample_trials.trials[index], PrivilegedTeacher, seed=3)
    assert rec.status == "ok"
    assert rec.insertion_correct and rec.score["tier3_kind"] == "full"
    assert rec.score["tier3"] == 75.0
    assert not rec.offlimit_contacts and rec.score["contact_penalty"] == 0.0
    assert rec.score["total"] > 95.0
    tip = np.array(rec.tip_in_port_final["xyz"])
    assert np.linalg.norm(tip) < 3e-4  # the tip sits on the port frame


def test_straight_descent_with_2mm_lateral_error_jams(sample_trials):
    """No chamfer on the SFP cage: a 2 mm offset lands on the rim and never seats."""
    teacher = lambda: PrivilegedTeacher(TeacherConfig(lateral_gain=0.0, lateral_offset=(0.002, 0.0)))
    rec = run_episode(sample_trials.trials[0], teacher, seed=3, options=RunOptions(grasp_noise=False))
    assert rec.insertion_event is None
    assert rec.score["tier3_kind"] != "full"
    depth_left = -rec.tip_in_port_final["xyz"][2]
    assert depth_left > 0.04  # stuck at the mouth, 45.8 mm from the bottom
    _assert_tier3_recomputes(rec)


def test_wrong_port_scores_minus_12(sample_trials):
    wrong = lambda: PrivilegedTeacher(target=("nic_card_mount_0", "sfp_port_1"))
    rec = run_episode(sample_trials.trials[0], wrong, seed=3)
    assert rec.insertion_event == "nic_card_mount_0/sfp_port_1" and not rec.insertion_correct
    assert rec.score["tier3"] == -12.0 and rec.score["tier3_kind"] == "wrong_port"
    assert rec.score["duration"] == rec.score["smoothness"] == rec.score["efficiency"] == 0.0
    _assert_tier3_recomputes(rec)


def _assert_tier3_recomputes(rec):
    """Tier 3 recomputed from the JSON record alone (the final tip pose in the port frame, the port pose,
    the event) with `scoring.tier3_score` equals the stored score."""
    doc = json.loads(json.dumps(rec.to_json()))
    t3 = tier3_from_record(doc)
    assert t3.kind == doc["score"]["tier3_kind"]
    assert t3.score == pytest.approx(doc["score"]["tier3"], abs=1e-9)
    assert t3.depth_remaining_m == pytest.approx(doc["score"]["tier3_depth_remaining_m"], abs=1e-9)
    assert t3.distance_m == pytest.approx(doc["score"]["tier3_distance_m"], abs=1e-9)


def test_tier3_recomputes_from_the_final_tip_in_port_pose():
    """Synthetic records through every Tier 3 branch, on a port turned about every axis: the tip pose in
    the port frame goes back to world axes (the partial box is in world axes, not the port frame)."""
    from insertkit.board.depths import ENTRANCE_DEPTH
    from insertkit.transforms import make_T, pose_to_dict, rpy_to_rot

    port = make_T(rpy_to_rot(np.pi, 0.02, 0.7), [0.3, -0.1, 1.27])  # port z points down into the board

    def record(tip_xyz, event=None, success=True):
        return {
            "status": "ok",
            "plug_type": "sfp",
            "target": "m/p",
            "insertion_event": event,
            "success_returned": success,
            "d0_m": 0.2,
            "world_T_port": pose_to_dict(port),
            "tip_in_port_final": pose_to_dict(make_T(np.eye(3), tip_xyz)),
        }

    assert tier3_from_record(record([0, 0, 0], "m/p")).score == 75.0
    assert tier3_from_record(record([0, 0, 0], "m/q")).score == -12.0
    assert tier3_from_record(record([0, 0, 0], "m/p", success=False)).kind == "no_task_end"
    half = tier3_from_record(record([0.001, 0.0, -ENTRANCE_DEPTH["sfp"] / 2]))
    assert half.kind == "partial" and half.score == pytest.approx(44.0, abs=0.2)  # 38 + 12 * ~1/2
    assert half.depth_remaining_m == pytest.approx(ENTRANCE_DEPTH["sfp"] / 2, abs=1e-3)
    # 6 mm along the port's x, turned 0.7 rad about world z: 4.6 / 3.9 mm in world x / y, inside the box
    assert tier3_from_record(record([0.006, 0.0, -0.01])).kind == "partial"
    out = tier3_from_record(record([0.008, 0.0, -0.01]))  # 6.1 / 5.2 mm: outside
    assert out.kind == "proximity" and out.distance_m == pytest.approx(np.hypot(0.008, 0.01))
    assert tier3_from_record({**record([0, 0, 0]), "status": "aborted"}) is None


def test_parallel_equals_serial(sample_trials):
    trials = sample_trials.trials[:2]
    serial = run_batch(trials, PrivilegedTeacher, seed=11, workers=1)
    parallel = run_batch(trials, PrivilegedTeacher, seed=11, workers=2)
    for a, b in zip(serial, parallel, strict=True):
        assert a.score == b.score
        assert a.tip_in_port_final == b.tip_in_port_final
        for key in a.arrays:
            assert np.array_equal(a.arrays[key], b.arrays[key])


def test_cli_episode_writes_records(tmp_path, sample_trials):
    from tests.conftest import SAMPLE_CONFIG

    out = tmp_path / "run.json"
    main(
        [
            "episode",
            "--config",
            str(SAMPLE_CONFIG),
            "--policy",
            "teacher",
            "--json",
            str(out),
            "--arrays",
            str(tmp_path / "arrays"),
        ]
    )
    doc = json.loads(out.read_text())
    assert doc["summary"]["all"]["full"] == 3
    # The teacher drives the trial from ground truth: labelled privileged, like a privileged estimator.
    assert doc["privileged"] == ["port truth", "plug truth"] == doc["records"][0]["privileged"]
    rec = doc["records"][0]
    for key in ("tip_in_port_final", "score", "board", "task", "seed", "stage_times_s", "world_T_port"):
        assert key in rec
    assert set(rec["tip_in_port_final"]) == {"xyz", "quat_wxyz"}
    assert {"tier1", "tier2", "tier3", "total"} <= set(rec["score"])
    assert rec["success_returned"] is True and rec["policy_ok"] is True
    for r in doc["records"]:
        assert tier3_from_record(r).score == r["score"]["tier3"]
    arrays = np.load(tmp_path / "arrays" / "trial_1.npz")
    assert arrays["tcp_vel"].shape[1] == 3 and len(arrays["t"]) == len(arrays["tcp_vel"])
    assert len(arrays["t_force"]) == len(arrays["force"]) == len(arrays["t"]) // 5  # 100 Hz sensor
    _assert_rescores_offline(out, tmp_path / "arrays")


def _assert_rescores_offline(run_json, arrays_dir):
    """A fresh interpreter re-scores every record of a run from its JSON and arrays alone with
    `insertkit.scoring`, to the stored totals bit for bit, and never loads MuJoCo or the simulator."""
    code = (
        "import json, sys, numpy as np\n"
        "from insertkit.episodes.record import trace_from_record\n"
        "from insertkit.scoring import score_trial\n"
        f"doc = json.load(open({str(run_json)!r}))\n"
        "for r in doc['records']:\n"
        f"    a = dict(np.load({str(arrays_dir)!r} + '/' + r['trial'] + '.npz'))\n"
        "    assert score_trial(trace_from_record(r, a)).to_dict() == r['score'], r['trial']\n"
        "print(sorted(m for m in sys.modules if m == 'mujoco' or m.startswith('insertkit.sim')))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "[]"


@pytest.mark.parametrize(
    "text, needle",
    [
        ("trials: [unclosed\n", "line"),
        ("task_board_limits: {}\n", "task_board_limits"),
    ],
)
def test_cli_bad_config_exits_2_and_writes_nothing(tmp_path, capsys, text, needle):
    bad = tmp_path / "bad.yaml"
    bad.write_text(text)
    out = tmp_path / "run.json"
    with pytest.raises(SystemExit) as exc:
        main(["episode", "--config", str(bad), "--json", str(out)])
    assert exc.value.code == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("insertkit: error:") and needle in err and "\n" not in err
    assert not out.exists()


def test_cli_unknown_policy_exits_2(capsys):
    with pytest.raises(SystemExit) as exc:
        main(["episode", "--policy", "nope", "--trials", "1"])
    assert exc.value.code == 2
    assert "available: teacher" in capsys.readouterr().err


def test_time_limit_cancels_the_task(sample_trials):
    """A policy that never returns is cancelled at the task's time limit and earns no Tier 3."""
    import dataclasses

    from insertkit.board.config import Trial

    class Dawdler:
        name = "dawdler"

        def insert(self, cell):
            while True:
                cell.run(0.5)

    trial = sample_trials.trials[0]
    short = Trial(trial.name, trial.board, trial.cables, (dataclasses.replace(trial.task, time_limit=1.0),))
    rec = run_episode(short, Dawdler, seed=0)
    assert rec.status == "ok" and 1.0 <= rec.duration_s < 1.6
    assert rec.score["tier3"] == 0.0 and rec.score["tier3_kind"] == "no_task_end"
    assert rec.score["tier1"] == 1.0


def test_insertion_of_classifies_the_cells_event_against_its_task():
    """The one classification the trace, the env's `info["insertion"]` and the demos recorder share."""
    from types import SimpleNamespace

    from insertkit.scoring import InsertionOutcome
    from insertkit.sim.trace import insertion_of
    from insertkit.sim.workcell import InsertionEvent

    task = SimpleNamespace(target_module_name="nic_card_mount_0", port_name="sfp_port_0")
    assert insertion_of(None, task) is InsertionOutcome.NONE
    assert (
        insertion_of(InsertionEvent("nic_card_mount_0", "sfp_port_0", 1.0), task) is InsertionOutcome.CORRECT
    )
    assert insertion_of(InsertionEvent("nic_card_mount_0", "sfp_port_1", 1.0), task) is InsertionOutcome.WRONG
