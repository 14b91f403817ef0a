"""Batch robustness of `insertkit episode` (issue 14): an interrupted batch keeps every finished trial in
its journal and `--resume` finishes it with the records of an uninterrupted run; a plugin calling
sys.exit or a NaN force reading ends that trial with a recorded reason and the batch goes on; a
wrong-typed option or a trial name that reaches outside `--arrays` exits 2 before any trial runs."""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from insertkit.episodes.journal import Journal, journal_path
from insertkit.episodes.runner import RunOptions, _duration
from insertkit.episodes.staged import staged_factory
from insertkit.episodes.staged_batch import run_staged_batch
from insertkit.tools.cli import main
from insertkit.tools.trials import episode_trials
from tests.conftest import install_plugin_dist

BATCH = ["episode", "--policy", "teacher", "--trials", "4", "--plug", "balanced"]
WALL = ("wall_time_s",)  # wall-clock seconds: the only fields a rerun may change


def _cli(args: list[str], **kw) -> subprocess.Popen:
    cmd = [sys.executable, "-c", "from insertkit.tools.cli import main; main()", *args]
    return subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True, **kw)


def _records(path: Path) -> list[dict]:
    return [{k: v for k, v in r.items() if k not in WALL} for r in json.loads(path.read_text())["records"]]


def _journal_records(path: Path) -> int:
    if not path.is_file():
        return 0
    return sum(1 for line in path.read_text().splitlines()[1:] if line.endswith("}"))


def test_sigint_keeps_finished_trials_and_resume_equals_an_uninterrupted_run(tmp_path):
    ref, out = tmp_path / "ref.json", tmp_path / "r.json"
    reference = _cli([*BATCH, "--json", str(ref)])  # runs beside the interrupted one (2 cores)
    proc = _cli([*BATCH, "--json", str(out)])
    deadline = time.monotonic() + 60
    while _journal_records(journal_path(out)) < 1 and time.monotonic() < deadline and proc.poll() is None:
        time.sleep(0.1)
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, err
    assert err.strip().splitlines()[-1].startswith("insertkit: interrupted (SIGINT)")
    finished = _journal_records(journal_path(out))
    assert 1 <= finished < 4
    partial = json.loads(out.read_text())
    assert partial["interrupted"] is True and len(partial["records"]) >= 1

    resumed = _cli([*BATCH, "--json", str(out), "--resume"])
    _, err = resumed.communicate(timeout=120)
    assert resumed.returncode == 0, err
    _, err = reference.communicate(timeout=120)
    assert reference.returncode == 0, err
    assert "interrupted" not in json.loads(out.read_text())
    assert _records(out) == _records(ref)  # scores, final poses, events, stage times: all equal
    assert _journal_records(journal_path(out)) == 4  # the resumed run appended only the missing trials


def test_sigterm_stops_the_workers_and_resume_runs_only_the_missing_trials(tmp_path):
    out = tmp_path / "r.json"
    args = [*BATCH, "--workers", "2", "--json", str(out)]
    proc = _cli(args)
    deadline = time.monotonic() + 60
    while _journal_records(journal_path(out)) < 1 and time.monotonic() < deadline and proc.poll() is None:
        time.sleep(0.1)
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=30)  # returns promptly: the running workers are killed
    assert proc.returncode == 143, err
    lines = journal_path(out).read_text().splitlines()[1:]
    before = {json.loads(x)["trial"]: json.loads(x)["record"] for x in lines}
    assert 1 <= len(before) < 4

    resumed = _cli([*args, "--resume"])
    _, err = resumed.communicate(timeout=120)
    assert resumed.returncode == 0, err
    records = json.loads(out.read_text())["records"]
    assert [r["trial"] for r in records] == [f"trial_{i}" for i in range(1, 5)]  # trial order
    assert all(records[int(t[6:]) - 1] == rec for t, rec in before.items())  # kept, not rerun
    assert _journal_records(journal_path(out)) == 4


def test_resume_refuses_another_batchs_journal_and_drops_a_torn_line(tmp_path, capsys):
    out = tmp_path / "r.json"
    with pytest.raises(SystemExit) as e:
        main([*BATCH, "--json", str(out), "--resume"])
    assert e.value.code == 2 and "no journal" in capsys.readouterr().err
    Journal.create(journal_path(out), {"policy": "search"}).close()
    with pytest.raises(SystemExit) as e:
        main([*BATCH, "--json", str(out), "--resume"])
    err = capsys.readouterr().err
    assert e.value.code == 2 and "different batch" in err and len(err.strip().splitlines()) == 1
    assert not out.exists()

    path = tmp_path / "j.jsonl"
    journal = Journal.create(path, {"a": 1})
    journal.append({"index": 0})
    journal.close()
    with path.open("a") as f:
        f.write('{"index": 1, "trial": "tr')  # killed mid-write
    journal, entries = Journal.resume(path, {"a": 1})
    journal.append({"index": 1})
    journal.close()
    assert entries == [{"index": 0}]
    assert [json.loads(x)["index"] for x in path.read_text().splitlines()[1:]] == [0, 1]


def test_an_unwritable_json_place_exits_2_before_any_trial(tmp_path, capsys):
    blocker = tmp_path / "file"
    blocker.write_text("")
    with pytest.raises(SystemExit) as e:
        main([*BATCH, "--json", str(blocker / "r.json")])
    err = capsys.readouterr().err
    assert (
        e.value.code == 2
        and "--json" in err
        and "is not a folder" in err
        and len(err.strip().splitlines()) == 1
    )


def test_ctrl_c_in_any_verb_exits_130(monkeypatch):
    def interrupted():
        raise KeyboardInterrupt

    monkeypatch.setattr("insertkit.episodes.policies.available", interrupted)
    with pytest.raises(SystemExit) as e:
        main(["policies"])
    assert e.value.code == 130


def test_resume_without_json_exits_2(capsys):
    with pytest.raises(SystemExit) as e:
        main([*BATCH, "--resume"])
    assert e.value.code == 2 and "--resume needs --json" in capsys.readouterr().err


# A plugin that ends the process: the trial must end, not the batch.
EXITING = """
class ExitPolicy:
    name = "exiter"

    def reset(self, task, handoff):
        pass

    def act(self, obs):
        raise SystemExit(3)
"""


@pytest.fixture
def exiting_plugin(tmp_path, monkeypatch):
    install_plugin_dist(
        tmp_path, monkeypatch, "exit_policies", EXITING, "exiter = exit_policies:ExitPolicy\n"
    )


def test_a_plugin_calling_sys_exit_ends_its_trial_not_the_batch(exiting_plugin):
    trials = episode_trials(None, 2, 7, "balanced")
    make = staged_factory("exiter", estimator="truth", plug_pose="truth")
    results = run_staged_batch(trials, make, 7, 1, RunOptions())
    assert len(results) == 2
    for res in results:
        rec = res.record
        assert rec.abort_reason == "policy raised SystemExit: 3" and not rec.policy_ok
        assert rec.score["tier1"] == 0 and rec.score["tier3"] == 0


class _BrokenFactory:
    name = "broken"

    def __call__(self):
        raise RuntimeError("no policy today")


def test_a_policy_that_cannot_be_built_fails_its_trial_not_the_batch():
    trials = episode_trials(None, 2, 3, "balanced")
    results = run_staged_batch(trials, _BrokenFactory(), 3, 1, RunOptions())
    assert [r.record.trial for r in results] == ["trial_1", "trial_2"]
    for res in results:
        rec = res.record
        assert rec.status == "aborted" and rec.score is None and rec.policy == "broken"
        assert rec.abort_reason == "episode failed: RuntimeError: no policy today"


def test_a_nan_force_reading_voids_its_trial_and_the_batch_goes_on(tmp_path):
    out = tmp_path / "r.json"
    main(["episode", "--policy", "teacher", "--trials", "2", "--json", str(out), "--inject", "ft_nan@1.0"])
    records = json.loads(out.read_text())["records"]
    assert len(records) == 2
    for rec in records:
        assert rec["status"] == "aborted" and rec["score"] is None
        assert rec["abort_reason"].startswith("not scored: ValueError") and "finite" in rec["abort_reason"]
        (fault,) = rec["faults"]
        assert fault["fault"] == "ft_nan@1" and fault["outcome"] == "aborted" and fault["readings"] > 0


@pytest.mark.parametrize(
    "bad",
    ["ft_nan", "ft_nan@x", "ft_nan@-1", "camera@1", "ft_nan@1:2", "camera_drop@1:top", "ft_spike@1:-5"],
)
def test_bad_inject_exits_2(bad, capsys):
    with pytest.raises(SystemExit) as e:
        main(["episode", "--policy", "teacher", "--trials", "1", "--inject", bad])
    assert e.value.code == 2 and "--inject" in capsys.readouterr().err


def test_wrong_typed_lastmile_option_exits_2_before_any_trial(tmp_path, capsys):
    out = tmp_path / "r.json"
    args = ["episode", "--policy", "search", "--estimator", "truth", "--trials", "1", "--json", str(out)]
    with pytest.raises(SystemExit) as e:
        main([*args, "--lastmile-option", "follow_gain=abc"])
    err = capsys.readouterr().err
    assert e.value.code == 2 and len(err.strip().splitlines()) == 1
    assert "follow_gain='abc'" in err and "number" in err
    assert not out.exists() and not journal_path(out).exists()


def test_a_trial_name_outside_the_arrays_folder_exits_2(tmp_path, capsys):
    from insertkit.resources import resolve_config

    text = resolve_config("aic_sample").read_text().replace("  trial_1:", "  ../escaped_trial:", 1)
    config = tmp_path / "cfg" / "escape.yaml"
    config.parent.mkdir()
    config.write_text(text)
    arrays = tmp_path / "cfg" / "arrays"
    with pytest.raises(SystemExit) as e:
        main(["episode", "--config", str(config), "--arrays", str(arrays)])
    assert e.value.code == 2 and "escaped_trial" in capsys.readouterr().err
    assert not (tmp_path / "cfg" / "escaped_trial.npz").exists() and not arrays.exists()


def test_an_unstable_episode_ends_at_its_last_cycle_not_a_negative_time():
    # MuJoCo resets its clock when the physics diverges: the cell's time goes negative.
    cell = SimpleNamespace(time=-0.7, trace=SimpleNamespace(t=[0.002, 0.004, 1.25]))
    assert _duration(cell) == 1.25
    assert _duration(SimpleNamespace(time=-0.7, trace=SimpleNamespace(t=[]))) == 0.0
    assert _duration(SimpleNamespace(time=3.5, trace=None)) == 3.5


def test_interruptible_outside_the_main_thread_is_a_no_op():
    import threading

    from insertkit.episodes.interrupt import interruptible

    seen = []

    def body():
        with interruptible():
            seen.append(signal.getsignal(signal.SIGINT))

    before = signal.getsignal(signal.SIGINT)
    worker = threading.Thread(target=body)
    worker.start()
    worker.join()
    assert seen == [before] and signal.getsignal(signal.SIGINT) == before


def test_interrupted_carries_the_exit_code():
    from insertkit.episodes.interrupt import Interrupted

    assert Interrupted(signal.SIGINT).exit_code == 130 and Interrupted(signal.SIGTERM).exit_code == 143
    assert os.name != "posix" or Interrupted(signal.SIGTERM).signal_name == "SIGTERM"


# A plugin that blocks in act() on SFP trials (time.sleep: no simulated time passes, so --time-cap never
# fires) and hands back a zero action on SC trials.
SLEEPING = """
import time

import numpy as np

from insertkit.api import LastMileAction


class SleepPolicy:
    name = "sleeper"

    def reset(self, task, handoff):
        self.blocks = task.plug_type == "sfp"

    def act(self, obs):
        if self.blocks:
            time.sleep(3600)
        return LastMileAction(np.zeros(6))
"""


@pytest.fixture
def sleeping_plugin(tmp_path, monkeypatch):
    install_plugin_dist(
        tmp_path, monkeypatch, "sleep_policies", SLEEPING, "sleeper = sleep_policies:SleepPolicy\n"
    )


def test_a_blocking_plugin_ends_its_trial_at_the_trial_timeout_and_the_batch_goes_on(sleeping_plugin):
    trials = episode_trials(None, 2, 11, "balanced")  # sfp, sc
    make = staged_factory("sleeper", estimator="truth", plug_pose="truth", time_cap=0.5)
    t0 = time.monotonic()
    results = run_staged_batch(trials, make, 11, 1, RunOptions(), trial_timeout=3.0)
    wall = time.monotonic() - t0
    assert [r.record.trial for r in results] == ["trial_1", "trial_2"]
    sfp, sc = (r.record for r in results)
    assert sfp.status == "aborted" and sfp.score is None and not sfp.policy_ok
    assert sfp.abort_reason.startswith("trial timeout: not finished after 3 s of wall time")
    assert sc.status == "ok" and sc.score is not None and sc.abort_reason is None  # a fresh worker ran it
    assert results[1].diagnostics["lastmile"]["duration_s"] >= 0.5  # its own time cap ended it
    assert wall < 60  # a 3 s deadline and two worker start-ups: never the plugin's hour


def _faulted(n: int, seed: int, faults: tuple[str, ...]) -> list:
    from insertkit.episodes.faults import parse_fault

    trials = episode_trials(None, n, seed, "balanced")
    make = staged_factory(
        "search", estimator_options={"detector": "oracle"}, plug_pose="nominal", time_cap=5.0
    )
    return run_staged_batch(trials, make, seed, 1, RunOptions(faults=tuple(map(parse_fault, faults))))


def test_camera_faults_and_a_force_spike_are_recorded_with_what_the_tracker_did():
    faults = ("camera_drop@0:left", "tracking_loss@0:1", "ft_spike@4", "ft_nan@1000")
    (res,) = _faulted(1, 5, faults)
    rec = res.record
    assert rec.status == "ok" and rec.score is not None  # degraded sensors, still a scored trial
    drop, loss, spike, late = rec.faults
    assert [f["fault"] for f in rec.faults] == [
        "camera_drop@0:left",
        "tracking_loss@0:1",
        "ft_spike@4:100",
        "ft_nan@1000",
    ]
    # No view at the start pose: the tracker looked around (after the loss) and found the port there.
    assert loss["readings"] > 0 and loss["first_s"] == 0.0
    assert loss["tracker"]["look_around_views"] >= 1 and loss["tracker"]["found"] is True
    assert res.diagnostics["look_around"]["tried"][0]["found"]
    # The loss blinds all three cameras, the drop only the left one, but after the loss ends too.
    assert drop["readings"] > loss["readings"] // 3
    expected = "recovered" if rec.insertion_correct else "degraded"
    assert drop["outcome"] == loss["outcome"] == spike["outcome"] == expected
    # The spike is in the scored force trace, for SPIKE_S only.
    t, fz = rec.arrays["t_force"], np.abs(rec.arrays["force"][:, 2])
    assert fz[(t >= 4.0) & (t < 4.05)].min() > 50 and fz[t >= 4.1].max() < 50
    assert late == {
        "fault": "ft_nan@1000",
        "outcome": "not reached",
        "readings": 0,
        "first_s": None,
        "reason": None,
    }


def test_a_tracking_loss_that_outlasts_the_look_around_fails_the_trial_cleanly():
    (res,) = _faulted(1, 5, ("tracking_loss@0:600",))
    rec = res.record
    (loss,) = rec.faults
    assert rec.status == "ok" and not rec.success_returned and rec.insertion_event is None
    assert loss["outcome"] == "degraded" and "not found by the tracker" in loss["tracker"]["failure"]
    assert loss["tracker"]["look_around_views"] == 2 and loss["tracker"]["found"] is False


@pytest.mark.slow  # about 30 s on 2 shared cores: python -m pytest -m slow tests/test_batch_robustness.py
def test_sigkill_mid_batch_then_resume_equals_an_uninterrupted_run(tmp_path):
    """kill -9 gives no chance to flush: what survives is the fsynced journal (and a torn last line, which
    the resume drops); no final JSON is written; --resume finishes with an uninterrupted run's records."""
    batch = [*BATCH[:4], "3", *BATCH[5:]]  # three trials: the kill lands after the first or second
    ref, out = tmp_path / "ref.json", tmp_path / "r.json"
    reference = _cli([*batch, "--json", str(ref), "--arrays", str(tmp_path / "ref_arrays")])
    proc = _cli([*batch, "--json", str(out), "--arrays", str(tmp_path / "arrays")])
    deadline = time.monotonic() + 60
    while _journal_records(journal_path(out)) < 1 and time.monotonic() < deadline and proc.poll() is None:
        time.sleep(0.05)
    proc.kill()
    proc.communicate(timeout=30)
    assert proc.returncode == -signal.SIGKILL
    finished = _journal_records(journal_path(out))
    assert 1 <= finished < 3 and not out.exists()
    with journal_path(out).open("a") as f:
        f.write('{"index": 2, "trial": "tri')  # as if killed mid-write: the resume must drop it

    resumed = _cli([*batch, "--json", str(out), "--arrays", str(tmp_path / "arrays"), "--resume"])
    _, err = resumed.communicate(timeout=120)
    assert resumed.returncode == 0, err
    _, err = reference.communicate(timeout=120)
    assert reference.returncode == 0, err
    assert _records(out) == _records(ref)
    lines = journal_path(out).read_text().splitlines()
    assert all(x.endswith("}") for x in lines) and len(lines) == 4  # header + 3 trials, the torn line gone
    for name in ("trial_1", "trial_2", "trial_3"):  # the arrays too: the score re-computes offline
        with (
            np.load(tmp_path / "arrays" / f"{name}.npz") as a,
            np.load(tmp_path / "ref_arrays" / f"{name}.npz") as b,
        ):
            assert a.files == b.files and all(np.array_equal(a[k], b[k]) for k in a.files)
