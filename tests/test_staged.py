"""The staged runner end to end on the workcell: the handoff at each standoff, the built-in finishes on a
few trials, parallel equals serial, the estimators, and the `episode` verb with --json and --report."""

import json

import numpy as np
import pytest

from insertkit.episodes.estimators import (
    EstimatorUnavailableError,
    NoisyPortEstimator,
    UnknownEstimatorError,
    plug_pose_estimator,
    port_estimator,
)
from insertkit.episodes.runner import run_episode
from insertkit.episodes.staged import StagedConfig, StagedPolicy, staged_factory
from insertkit.episodes.staged_batch import run_staged_batch
from insertkit.lastmile import registry
from insertkit.sim.workcell import Workcell
from insertkit.tools.cli import main
from insertkit.transforms import inv, so3_log


class Probe:
    """A last-mile policy that records its handoff and holds still."""

    name = "probe"
    seen: list = []  # noqa: RUF012

    def reset(self, task, handoff):
        Probe.seen.append((task, handoff))

    def act(self, obs):
        return np.zeros(6)


@pytest.fixture
def probe(monkeypatch):
    monkeypatch.setitem(registry.BUILTIN, "probe", "tests.test_staged:Probe")
    Probe.seen = []
    return Probe


@pytest.mark.parametrize("standoff", [0.04, 0.01, 0.0])
@pytest.mark.parametrize("index", [0, 2])  # SFP and SC trials of the engine's sample
def test_handoff_at_each_standoff(probe, sample_trials, standoff, index):
    """With exact estimates the geometry hands over with the true tip on the axis at the standoff."""
    trial = sample_trials.trials[index]
    cfg = StagedConfig(lastmile="probe", estimator="truth", plug_pose="truth", handoff=standoff, time_cap=0.1)
    policy = StagedPolicy(cfg)
    cell = Workcell(trial, seed=4)
    assert policy.insert(cell) is True
    ((task, handoff),) = probe.seen
    assert task.plug_type == cell.plug_type and handoff.standoff == standoff
    assert handoff.entrance_depth == cell.entrance_depth()
    true = policy.diagnostics["handoff_true"]
    assert true["standoff_mm"] == pytest.approx(standoff * 1e3, abs=0.6)
    assert true["lateral_mm"] < 0.6 and true["axis_angle_deg"] < 0.5
    assert list(cell.stage_times) == [
        "estimate",
        "approach",
        *(["descend"] if "descend" in cell.stage_times else []),
        "lastmile",
    ]
    # No contact with the board on the way, and no insertion yet.
    assert not cell.offlimit_contacts and cell.event is None
    cell.close()


@pytest.mark.parametrize("lastmile", ["search", "geometric"])
def test_finishes_seat_sample_trials_with_noisy_estimates(sample_trials, lastmile):
    plug_pose = "nominal" if lastmile == "search" else "truth"
    factory = staged_factory(lastmile, estimator="noisy", plug_pose=plug_pose)
    results = run_staged_batch(sample_trials.trials[1:3], factory, seed=21)
    for res in results:
        rec, diag = res.record, res.diagnostics
        assert rec.status == "ok" and rec.policy == lastmile
        assert rec.full_insertion and rec.insertion_correct
        assert not rec.offlimit_contacts and rec.score["force_penalty"] == 0.0
        assert rec.score["total"] > 90.0
        assert set(rec.stage_times_s) >= {"estimate", "approach", "lastmile"}
        for key in ("port_estimate", "plug_estimate", "plan", "handoff_true", "lastmile"):
            assert key in diag
        pe = diag["port_estimate"]
        assert 0 < pe["pos_err_mm"] < 1.0
        assert np.hypot(pe["lateral_mm"], pe["axial_mm"]) == pytest.approx(pe["pos_err_mm"])
        assert max(pe["tilt_deg"], abs(pe["twist_deg"])) <= pe["rot_err_deg"] + 1e-9
        assert not diag["lastmile"]["capped"]


def test_parallel_equals_serial(sample_trials):
    trials = sample_trials.trials[:2]
    factory = staged_factory("search", estimator="noisy", plug_pose="truth", handoff=0.01)
    serial = run_staged_batch(trials, factory, seed=5, workers=1)
    parallel = run_staged_batch(trials, factory, seed=5, workers=2)
    for a, b in zip(serial, parallel, strict=True):
        assert a.record.score == b.record.score
        assert a.record.tip_in_port_final == b.record.tip_in_port_final
        for key in a.record.arrays:
            assert np.array_equal(a.record.arrays[key], b.record.arrays[key])
        strip = lambda d: {k: v for k, v in d.items() if k != "wall_s"}
        assert strip(a.diagnostics) == strip(b.diagnostics)


def test_noisy_estimator_is_seeded_and_leaves_the_cell_stream_alone(sample_trials):
    trial = sample_trials.trials[0]
    est = NoisyPortEstimator(pos_sigma=1e-3, rot_sigma=0.01)
    a, b = Workcell(trial, seed=9), Workcell(trial, seed=9)
    Ta, cov = est.estimate(a)
    Tb, _ = est.estimate(b)
    assert np.array_equal(Ta, Tb) and cov.shape == (6, 6) and cov[0, 0] == pytest.approx(1e-6)
    assert a.rng.random() == b.rng.random()  # estimating drew nothing from the cell's own generator
    Tc, _ = est.estimate(Workcell(trial, seed=10))
    assert not np.array_equal(Ta, Tc)
    d = inv(a.port().world_T_port) @ Ta
    assert 0 < np.linalg.norm(d[:3, 3]) < 0.006 and 0 < np.linalg.norm(so3_log(d[:3, :3])) < 0.06
    truth, zero = port_estimator("truth").estimate(a)
    assert np.array_equal(truth, a.port().world_T_port) and not zero.any()
    assert np.array_equal(plug_pose_estimator("truth").estimate(a), a.tcp_T_tip_true)
    assert np.array_equal(plug_pose_estimator("nominal").estimate(a), a.tcp_T_tip_nominal)
    a.close()
    b.close()


def _tracker_weights() -> bool:
    try:
        from insertkit.tracker.learned import WEIGHTS_DIR
    except ImportError:
        return False
    return WEIGHTS_DIR.is_dir() and any(WEIGHTS_DIR.iterdir())


def test_tracker_estimator_says_what_is_missing_and_unknown_names_list_the_known():
    if _tracker_weights():
        pytest.skip("the tracker's trained detector is installed")
    with pytest.raises(EstimatorUnavailableError, match="--estimator noisy"):
        port_estimator("tracker")
    with pytest.raises(UnknownEstimatorError, match="truth, noisy, tracker"):
        port_estimator("oracle")
    with pytest.raises(UnknownEstimatorError, match="nominal, truth, vision"):
        plug_pose_estimator("guess")


def test_tracker_estimator_with_oracle_keypoints(sample_trials):
    """The tracker's CAD fit behind the estimator protocol (oracle keypoints: a diagnostic)."""
    pytest.importorskip("insertkit.tracker.tracker")
    est = port_estimator("tracker", detector="oracle")
    cell = Workcell(sample_trials.trials[0], seed=3)
    T, cov = est.estimate(cell)
    d = inv(cell.port().world_T_port) @ T
    assert np.linalg.norm(d[:3, 3]) < 5e-4 and np.linalg.norm(so3_log(d[:3, :3])) < np.deg2rad(0.5)
    assert cov.shape == (6, 6) and np.all(np.diag(cov)[:3] < (1e-3) ** 2)  # translation block first
    cell.close()


def test_learned_tracker_through_the_pipeline_seats_sample_trials(sample_trials):
    """`--estimator tracker` (learned keypoints) drives `search` to a full insertion on an SFP and the SC
    sample trial; the port error is recorded with its split in the port frame, and Tier 3 recomputes."""
    if not _tracker_weights():
        pytest.skip("the tracker's trained detector is not installed")
    from insertkit.episodes.record import tier3_from_record

    factory = staged_factory("search")  # the defaults: the learned tracker and the wrist-image plug pose
    for res in run_staged_batch([sample_trials.trials[0], sample_trials.trials[2]], factory, seed=3):
        rec, pe = res.record, res.diagnostics["port_estimate"]
        assert rec.full_insertion and not rec.offlimit_contacts
        assert pe["pos_err_mm"] < 1.0 and pe["rot_err_deg"] < 2.0
        assert (
            pe["lateral_mm"] <= pe["pos_err_mm"] + 1e-9 and abs(pe["twist_deg"]) <= pe["rot_err_deg"] + 1e-9
        )
        assert res.diagnostics["pipeline"]["estimator"] == "tracker"  # learned: the default detector
        assert res.diagnostics["pipeline"]["plug_pose"] == "vision"
        assert res.record.privileged == [] and res.diagnostics["pipeline"]["privileged"] == []
        assert tier3_from_record(json.loads(json.dumps(res.to_json()))).score == 75.0


class _StopError(Exception):
    pass


def test_the_default_pipeline_is_deployable(monkeypatch):
    """Without options the staged pipeline reads no ground truth: the tracker's port estimate and the
    wrist-image plug pose, in the library and on the command line; privileged estimators are labelled."""
    from insertkit.episodes import staged_batch
    from insertkit.episodes.estimators import privileged_inputs

    cfg = StagedConfig()
    assert (cfg.estimator, cfg.plug_pose) == ("tracker", "vision") and cfg.privileged() == []
    assert staged_factory("geometric").config.privileged() == []
    assert privileged_inputs("tracker", "nominal") == []  # the configured grasp is known from the task
    assert privileged_inputs("noisy", "vision") == ["port truth"]
    assert privileged_inputs("tracker", "truth", {"detector": "oracle"}) == ["port truth", "plug truth"]
    assert StagedConfig(lastmile="gt_pose").privileged() == ["port truth"]  # the ablation itself
    made = []

    def capture(trials, factory, *a, **k):
        made.append(factory)
        raise _StopError

    monkeypatch.setattr(staged_batch, "run_staged_batch", capture)
    if not _tracker_weights():
        pytest.skip("the tracker's trained detector is not installed (the CLI checks it first)")
    with pytest.raises(_StopError):
        main(["episode", "--policy", "search", "--trials", "1"])
    assert (made[0].config.estimator, made[0].config.plug_pose) == ("tracker", "vision")
    assert made[0].config.privileged() == []


def test_cli_staged_episode_json_and_report(tmp_path, capsys):
    out, rep = tmp_path / "run.json", tmp_path / "report"
    main(
        [
            "episode",
            "--policy",
            "geometric",
            "--trials",
            "2",
            "--plug",
            "balanced",
            "--seed",
            "3",
            "--estimator",
            "truth",
            "--plug-pose",
            "truth",
            "--handoff",
            "0.01",
            "--json",
            str(out),
            "--report",
            str(rep),
        ]
    )
    doc = json.loads(out.read_text())
    # Privileged estimators ran: the JSON, every record, the printed table and the report say so.
    assert doc["privileged"] == ["port truth", "plug truth"] == doc["summary"]["all"]["privileged"]
    assert all(r["privileged"] == ["port truth", "plug truth"] for r in doc["records"])
    assert "privileged: port truth, plug truth" in capsys.readouterr().out
    assert "privileged: port truth, plug truth" in (rep / "summary.md").read_text()
    assert doc["pipeline"]["lastmile"] == "geometric" and doc["pipeline"]["handoff"] == 0.01
    assert doc["summary"]["all"]["trials"] == 2 and set(doc["summary"]) == {"all", "sfp", "sc"}
    assert {"estimate", "approach", "lastmile"} <= set(doc["summary"]["all"]["stage_s"])
    rec = doc["records"][0]
    assert set(rec["tip_in_port_final"]) == {"xyz", "quat_wxyz"} and "staged" in rec
    assert rec["staged"]["pipeline"]["estimator"] == "truth"
    from insertkit.episodes.record import tier3_from_record

    for r in doc["records"]:  # Tier 3 recomputes from the record's final tip pose in the port frame
        t3 = tier3_from_record(r)
        assert (t3.kind, t3.score) == (r["score"]["tier3_kind"], pytest.approx(r["score"]["tier3"]))
    assert "handoff_lateral_mm_median" in doc["handoff_stats"]["all"]
    for name in ("score_distribution.png", "tip_offsets.png", "handoff_offsets.png", "summary.md"):
        assert (rep / name).stat().st_size > 0


@pytest.mark.parametrize(
    "args, needle",
    [
        (["--estimator", "tracker"], "'tracker'"),
        (["--estimator", "oracle"], "--estimator 'oracle'"),
        (["--plug-pose", "guess"], "--plug-pose 'guess'"),
        (["--handoff", "-0.01"], "--handoff"),
    ],
)
def test_cli_bad_staged_options_exit_2(tmp_path, capsys, args, needle):
    if args[1] == "tracker" and _tracker_weights():
        pytest.skip("the tracker's trained detector is installed")
    out = tmp_path / "run.json"
    with pytest.raises(SystemExit) as exc:
        main(["episode", "--policy", "search", "--trials", "1", *args, "--json", str(out)])
    assert exc.value.code == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("insertkit: error:") and needle in err and "\n" not in err
    assert not out.exists()


def test_staged_policy_works_with_the_plain_runner(sample_trials):
    rec = run_episode(
        sample_trials.trials[2], staged_factory("geometric", estimator="truth", plug_pose="truth"), seed=2
    )
    assert rec.full_insertion and rec.policy == "geometric"


class _Blind:
    name = "blind"

    def estimate(self, cell):
        raise RuntimeError("target not found")


def test_an_estimator_failure_is_recorded_and_reports_still_build(monkeypatch, sample_trials, tmp_path):
    from insertkit.episodes import estimators
    from insertkit.episodes.report import handoff_stats, write_report

    monkeypatch.setitem(estimators.PORT_ESTIMATORS, "blind", _Blind)
    trials = sample_trials.trials[:2]
    ok = run_staged_batch(
        trials[:1], staged_factory("geometric", estimator="truth", plug_pose="truth"), seed=1
    )
    bad = run_staged_batch(trials[1:], staged_factory("geometric", estimator="blind"), seed=2)
    assert "target not found" in bad[0].record.abort_reason and bad[0].record.score["tier1"] == 0.0
    results = ok + bad
    records, diags = [r.record for r in results], [r.diagnostics for r in results]
    assert handoff_stats(records, diags)["all"]["trials"] == 1
    written = write_report(records, tmp_path, "mixed", diags)
    assert {p.name for p in written} >= {"summary.md", "tip_offsets.png"}


def test_workers_with_the_learned_tracker_neither_hang_nor_change_results(tmp_path):
    """The parent loads torch (it checks the detector and builds its engine) before the pool starts:
    forked workers used to wait forever on the parent's thread-pool locks. Spawned ones run, and give
    the serial run's records at the same thread count (the detector's float reductions, and so its
    last bits, depend on it; each of two workers on two cores gets one thread)."""
    import json
    import subprocess
    import sys

    def run(workers: int) -> list[dict]:
        out = tmp_path / f"w{workers}.json"
        args = ["--trials", "2", "--plug", "balanced", "--seed", "6161", "--json", str(out)]
        cli = [sys.executable, "-m", "insertkit.tools.cli", "--threads", str(workers)]  # 1 per process
        cmd = [*cli, "episode", "--policy", "search", *args]
        subprocess.run([*cmd, "--workers", str(workers)], check=True, capture_output=True, timeout=240)
        doc = json.loads(out.read_text())
        assert doc["privileged"] == [] and doc["detector_engine"]["precision"]
        return doc["records"]

    parallel, serial = run(2), run(1)
    for a, b in zip(serial, parallel, strict=True):
        assert a["score"] == b["score"] and a["tip_in_port_final"] == b["tip_in_port_final"]
