"""`insertkit aic run`: challenge policies, unmodified, in the real cell (one trial each, short limits).

The three-trial figures (WaveArm and CheatCode on the whole sample config) are slow tests:
`python -m pytest tests/test_aic_run.py -m slow`."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import yaml

from insertkit.aic.bridge import ENGINE_WAITS_S, BridgeOptions
from insertkit.aic.run import AicFactory
from insertkit.episodes.runner import RunOptions, run_episode
from insertkit.sim.world import WORLD_T_ROBOT_BASE, WorldOptions
from insertkit.transforms import inv, pose_from_dict

EXAMPLES = Path(__file__).resolve().parents[2] / "shared" / "reference" / "aic_api" / "example_policies"
PROBES = Path(__file__).resolve().parent / "aic_policies"
needs_examples = pytest.mark.skipif(not EXAMPLES.is_dir(), reason=f"no example policies at {EXAMPLES}")
SMALL = RunOptions(world=WorldOptions(camera_scale=0.1))


def run(trial, policy: str, seed: int = 0, **options):
    made = []
    factory = AicFactory(policy, BridgeOptions(**options), (str(EXAMPLES), str(PROBES)))

    def make():
        made.append(factory())
        return made[-1]

    record = run_episode(trial, make, seed, SMALL)
    return record, made[0].diagnostics


def feedback(diag) -> list[str]:
    return diag["bridge"]["feedback"]


@needs_examples
def test_wavearm_runs_unmodified_and_scores_no_penalty(sample_trials):
    rec, diag = run(sample_trials.trials[2], "WaveArm")  # the SC trial: the wave passes far from its port
    assert rec.status == "ok" and rec.policy_ok and rec.success_returned
    assert 10.0 <= rec.duration_s < 10.3  # its 10 s loop on the simulated clock
    s = rec.score
    assert s["force_penalty"] == 0 and s["contact_penalty"] == 0 and s["tier3"] == 0.0
    assert diag["bridge"]["observations"] == 40 and diag["bridge"]["motion_updates"] == 40
    assert feedback(diag) == ["waving the arm around"]
    times = [float(m.split(": ")[1]) for _, _, m in diag["log"] if m.startswith("observation time")]
    at_goal = ENGINE_WAITS_S + 0.3  # the clock at the goal: the engine's waits and the cell's settle
    assert np.allclose(times[:3], np.array([0.25, 0.5, 0.75]) + at_goal)  # 20 Hz stamps, sim seconds
    y = rec.arrays["tcp_pos"][:, 1]
    assert np.ptp(y) > 0.2  # it waved: world y = 0.2 - base y, swept over 0.15..0.75 m


@needs_examples
def test_cheatcode_inserts_with_ground_truth(sample_trials):
    # Uncharged: its timeline is then the same on a loaded machine (the charge has its own test).
    rec, _ = run(sample_trials.trials[2], "CheatCode", seed=2, ground_truth=True, charge_wall_time=False)
    assert rec.score["tier3_kind"] == "full" and rec.insertion_correct
    assert rec.score["force_penalty"] == 0 and rec.score["contact_penalty"] == 0
    assert rec.privileged == ["port truth", "plug truth"]
    assert 30.0 < rec.duration_s < 34.0  # 5 s approach, ~20 s descent, its 5 s wait (the arm frozen)


def test_no_ground_truth_frame_or_privileged_attribute_without_the_flag(sample_trials):
    trial = sample_trials.trials[0]
    rec, diag = run(trial, "aic_probes.GroundTruthProbe", time_limit_s=1.0)
    said = feedback(diag)
    assert said[0] == "no frame: LookupException"
    assert said[1] == "attrs _clock _logger _tf_buffer"
    types = said[2].split()[1:]
    assert not [t for t in types if "sim." in t or "Workcell" in t or "bridge" in t.lower()], types
    assert rec.privileged == []

    rec, diag = run(trial, "aic_probes.GroundTruthProbe", time_limit_s=1.0, ground_truth=True)
    x, y, z = (float(v) for v in feedback(diag)[0].split()[1:])
    base_T_port = inv(WORLD_T_ROBOT_BASE) @ pose_from_dict(rec.world_T_port)
    assert np.allclose([x, y, z], base_T_port[:3, 3], atol=1e-9)
    assert rec.privileged == ["port truth", "plug truth"]


def test_wall_time_is_charged_to_the_simulated_clock(sample_trials):
    trial = sample_trials.trials[0]
    _, diag = run(trial, "aic_probes.ClockProbe", time_limit_s=2.0)
    busy_ns, sleep_ns, sec, nanosec = (int(v) for v in feedback(diag)[0].split())
    assert busy_ns >= 0.3e9  # the 0.3 s it computed without a call cost 0.3 s of task time
    assert sleep_ns == 500_000_000
    since_goal = sec + nanosec * 1e-9 - (ENGINE_WAITS_S + 0.3)
    assert abs(since_goal - (busy_ns + sleep_ns) * 1e-9) < 0.05  # the latest 20 Hz stamp
    _, diag = run(
        trial, "aic_probes.ClockProbe", time_limit_s=2.0, charge_wall_time=False, clock_at_goal_s=60
    )
    busy_ns, sleep_ns, sec, nanosec = (int(v) for v in feedback(diag)[0].split())
    assert busy_ns == 0 and sleep_ns == 500_000_000 and (sec, nanosec) == (60, 500_000_000)


def test_the_time_limit_cancels_a_policy_that_swallows_exceptions(sample_trials):
    rec, _ = run(sample_trials.trials[0], "aic_probes.Forever", time_limit_s=1.5)
    assert rec.policy_ok and not rec.success_returned and rec.score["tier3"] == 0
    assert 1.5 <= rec.duration_s < 1.6


def _cli(*args: str, cwd: Path, capsys) -> tuple[int, str]:
    """`insertkit aic run ARGS` in this process (an interpreter per call costs ~5 s of imports)."""
    from insertkit.tools.cli import main

    capsys.readouterr()
    with pytest.MonkeyPatch.context() as mp:
        mp.chdir(cwd)
        try:
            main(["aic", "run", *args])
            code = 0
        except SystemExit as exc:
            code = int(exc.code or 0)
    return code, capsys.readouterr().err


def test_cli_bad_policy_is_one_line_and_exit_2(tmp_path, capsys):
    args = ("--config", "aic_sample", "--out", "o")
    code, err = _cli("aic_probes.BadImport", "--path", str(PROBES), *args, cwd=tmp_path, capsys=capsys)
    assert code == 2, err
    assert err.count("\n") == 1 and "'rclpy.node'" in err and "supported:" in err
    code, err = _cli("no_such_pkg.Policy", *args, cwd=tmp_path, capsys=capsys)
    assert code == 2 and "no module 'no_such_pkg'" in err and "--path" in err
    code, err = _cli("aic_probes", "--path", str(PROBES), *args, cwd=tmp_path, capsys=capsys)
    assert code == 2 and err.count("\n") == 1 and "class aic_probes not in module aic_probes" in err
    code, err = _cli("WaveArm", "--camera-scale", "3", *args, cwd=tmp_path, capsys=capsys)
    assert code == 2 and "--camera-scale" in err
    code, err = _cli("WaveArm", "--clock-at-goal", "-1", *args, cwd=tmp_path, capsys=capsys)
    assert code == 2 and err.count("\n") == 1 and "--clock-at-goal -1.0" in err
    assert not (tmp_path / "o").exists()  # nothing written before the input is known good


def test_cli_writes_the_engines_scoring_yaml(tmp_path, capsys):
    code, err = _cli(
        "aic_probes.ClockProbe",
        "--path",
        str(PROBES),
        "--trials",
        "1",
        "--time-limit",
        "2",
        "--camera-scale",
        "0.1",
        "--out",
        "out",
        cwd=tmp_path,
        capsys=capsys,
    )
    assert code == 0, err
    doc = yaml.safe_load((tmp_path / "out" / "scoring.yaml").read_text())
    assert list(doc) == ["total", "trial_1"]
    trial = doc["trial_1"]
    assert list(trial) == ["tier_1", "tier_2", "tier_3"]
    assert list(trial["tier_2"]["categories"]) == [
        "insertion force",
        "contacts",
        "duration",
        "trajectory smoothness",
        "trajectory efficiency",
    ]
    for entry in (trial["tier_1"], trial["tier_3"], *trial["tier_2"]["categories"].values()):
        assert set(entry) == {"score", "message"}
    assert trial["tier_1"]["score"] == 1.0 and trial["tier_3"]["score"] == 0.0  # returned False: no task end
    assert (tmp_path / "out" / "results.json").is_file() and (
        tmp_path / "out" / "logs" / "trial_1.log"
    ).is_file()


@pytest.mark.slow
@needs_examples
def test_sample_config_figures(sample_trials):
    """The figures of docs/experiments/2026-12-17-aic-bridge.md, on the clock without wall-time charge (so
    they repeat): WaveArm runs all three trials without penalty; CheatCode never takes a penalty and inserts
    the SC trial on every seed, while on the SFP trials it stops on the cage's rim: it aims the tip at the
    seat's x, y, and the port axis leans 0.72 deg, so at the mouth the tip is ~0.6 mm off the axis with
    0.5 mm of clearance (its gains of 0.5 press it on the rim harder, as aic_controller does)."""
    for trial in sample_trials.trials:
        rec, _ = run(trial, "WaveArm", charge_wall_time=False)
        assert rec.policy_ok and rec.score["force_penalty"] == 0 and rec.score["contact_penalty"] == 0
    for trial in sample_trials.trials:
        for seed in range(3):
            rec, _ = run(trial, "CheatCode", seed=seed, ground_truth=True, charge_wall_time=False)
            assert rec.score["force_penalty"] == 0 and rec.score["contact_penalty"] == 0
            if trial.task.plug_type == "sc":
                assert rec.score["tier3_kind"] == "full", (trial.name, seed)
                continue
            x, y, z = pose_from_dict(rec.tip_in_port_final)[:3, 3]
            assert abs(z + 0.0458) < 0.0005 and 0.0004 < abs(y) < 0.0008, (trial.name, seed, x, y, z)


def test_rendering_the_images_a_policy_reads_costs_it_no_task_time(sample_trials):
    _, diag = run(sample_trials.trials[0], "aic_probes.ImageProbe", time_limit_s=1.0)
    ns, n_pixels, width, height, fx = diag["bridge"]["feedback"][0].split()
    assert int(ns) < 20_000_000  # rendering three views takes ~0.1-0.5 s of wall time here; not charged
    assert int(n_pixels) == 3 * int(width) * int(height) * 3 and diag["bridge"]["images_rendered"] == 3
    assert (int(width), int(height)) == (115, 102) and abs(
        float(fx) - 1236.6 * 0.1
    ) < 1.0  # CameraInfo follows
