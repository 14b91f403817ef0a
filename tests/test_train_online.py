"""The trainer's online-learning safeguards in short real runs: checkpoints that survive damage and logs cut
back to them on resume, HIL-SERL's storage rule, the Recovery Buffer in the batches, held-out checkpoint
selection and the learner-health warning.

The trainer runs are marked slow (minutes on 2 shared cores): `python -m pytest -m slow tests/test_train_online.py`.
The damage cases themselves are fast unit tests in tests/test_rl_resume.py."""

import csv
import dataclasses
import json

import numpy as np
import pytest
import torch

from insertkit.lastmile.rl.checkpoint import latest_checkpoint
from insertkit.lastmile.rl.health import QPeakConfig
from insertkit.lastmile.rl.replay import ReplayBuffer
from insertkit.lastmile.training.train import Trainer
from insertkit.tools.cli import main
from tests.test_train import TINY, tiny
from tests.test_train_prior import demos  # noqa: F401  (demos: the recorded-demonstrations fixture)


def _rows(path):
    with path.open(newline="") as f:
        return list(csv.DictReader(f))


def _best_episode(sel):
    """The episode of selection.csv's best row: most seats, then the higher mean Tier 3, then the earliest."""
    return int(
        max(sel, key=lambda r: (int(r["full"]), float(r["mean_tier3"]), -int(r["episode"])))["episode"]
    )


def _deploy_best_episode(run):
    """The episode deploy_best/ was exported at (0: the initial actor)."""
    return json.loads((run / "deploy_best" / "policy.json").read_text())["provenance"].get("episode", 0)


@pytest.mark.slow
def test_a_killed_run_resumes_from_the_newest_intact_checkpoint_with_its_logs_cut_back(tmp_path, monkeypatch):
    import insertkit.lastmile.training.train as train_mod

    cfg = tiny(intervene=0.5, eval_episodes=0, steps=40, max_episode_steps=10)
    whole = Trainer(cfg, tmp_path / "whole")
    assert whole.run()["episodes"] >= 4
    real = train_mod.save_checkpoint

    class KilledError(Exception):
        pass

    def save(directory, agent, buffers, sampler, extra):
        if extra["episode"] >= 4:  # killed after logging episode 4, before its checkpoint
            raise KilledError
        real(directory, agent, buffers, sampler, extra)

    with monkeypatch.context() as m:
        m.setattr(train_mod, "save_checkpoint", save)
        with pytest.raises(KilledError):
            Trainer(cfg, tmp_path / "split").run()
    split = tmp_path / "split"
    assert len(_rows(split / "episodes.csv")) == 4  # episode 4 logged, not checkpointed
    newest = latest_checkpoint(split / "checkpoints")
    assert json.loads((newest / "state.json").read_text())["extra"]["episode"] == 3
    data = (newest / "agent.pt").read_bytes()
    (newest / "agent.pt").write_bytes(data[: len(data) // 3])  # and its newest checkpoint damaged
    events = []
    resumed = Trainer(cfg, split, progress=lambda e, d: events.append((e, d)))
    resumed.run()
    notes = [d["note"] for e, d in events if e == "checkpoint"]
    assert len(notes) == 1 and "agent.pt does not match its sha256" in notes[0]
    (resume,) = [d for e, d in events if e == "resume"]
    assert resume["episode"] == 2 and resume["logged_episodes"] == 2  # episodes 3 and 4 cut, then rerun
    for name in ("episodes.csv", "learner.csv"):  # no episode twice, and the rerun equals the original
        assert (split / name).read_text() == (tmp_path / "whole" / name).read_text(), name
    for a, b in zip(whole.agent.actor.parameters(), resumed.agent.actor.parameters(), strict=True):
        assert torch.equal(a, b)


def test_an_empty_agent_pt_with_no_older_checkpoint_is_one_line_and_exit_2(tmp_path, capsys):
    args = [
        "train", "--policy", "residual_sac", "--handoff", "0.01", "--steps", "12", "--max-episode-steps", "6",
        "--eval-episodes", "0", "--batch", "8", "--utd", "1", "--critics", "2", "--image-size", "16",
        "--logdir", str(tmp_path / "run"), "--intervene", "0",
    ]  # fmt: skip
    main(args)
    (ckpt,) = (tmp_path / "run" / "checkpoints").glob("step-*")
    (ckpt / "agent.pt").write_bytes(b"")
    capsys.readouterr()
    with pytest.raises(SystemExit) as e:
        main([*args[:6], "24", *args[7:]])
    err = capsys.readouterr().err.strip()
    assert e.value.code == 2 and "\n" not in err
    assert (
        "no intact checkpoint" in err
        and "agent.pt does not match its sha256" in err
        and "fresh --logdir" in err
    )


@pytest.mark.slow
def test_storage_rule_recovery_share_selection_and_health_in_one_run(demos, tmp_path):  # noqa: F811
    from insertkit.lastmile.rl.health import QPeakMonitor
    from insertkit.lastmile.training.recovery import RecoveryGate

    health = QPeakConfig(window=1, drop=1e-6, min_after=1)  # any fall after a peak: the plumbing fires
    cfg = tiny(
        steps=90,
        eval_episodes=1,
        intervene=1.0,
        intervene_final=1.0,
        intervene_after=5,
        intervened_to_prior=True,
        recovery_fraction=0.2,
        # Every step off the axis by a micrometre counts as an error state, and the operator's y/n says
        # yes: every episode is a recovery, so the third buffer fills in a short run.
        recovery=RecoveryGate(capture_radius=1e-6, face_band=0.05),
        select_episodes=1,
        health=health,
    )
    events = []
    t = Trainer(
        cfg, tmp_path / "run", prior=demos, progress=lambda e, d: events.append((e, d)), ask=lambda r: True
    )
    n_prior = len(t.prior)
    summary = t.run()
    run = tmp_path / "run"
    eps = _rows(run / "episodes.csv")
    intervened = sum(int(r["intervention_steps"]) for r in eps)
    assert len(eps) >= 3 and all(int(r["intervention_steps"]) > 0 for r in eps)
    # HIL-SERL's storage rule: every transition online, the intervened ones also in the prior.
    ckpt = latest_checkpoint(run / "checkpoints")
    assert len(ReplayBuffer.load(ckpt / "prior.npz")) == n_prior + intervened == len(t.prior)
    assert len(ReplayBuffer.load(ckpt / "online.npz")) == summary["env_steps"]
    recovery = ReplayBuffer.load(ckpt / "recovery.npz")
    assert len(recovery) == sum(int(r["recovery_rows"]) for r in eps) == summary["env_steps"]
    learner = _rows(run / "learner.csv")
    assert int(float(learner[-1]["recovery_size"])) > 0
    # Held-out selection: the initial actor first, then every checkpoint; deploy_best is the best row's.
    sel = _rows(run / "selection.csv")
    assert sel[0]["episode"] == "0" and len(sel) == len([e for e, _ in events if e == "select"]) == 1 + len(
        eps
    )
    best = _best_episode(sel)
    assert summary["best"]["episode"] == best
    assert _deploy_best_episode(run) == best
    assert "best" in summary["ladder"]  # a rung beside the last checkpoint's
    # Learner health: the run's warnings are exactly what its own mean-Q series gives the monitor.
    mon = QPeakMonitor(health)
    expected = [i for i, r in enumerate(learner) if mon.update(float(r["q_mean"])) is not None]
    warned = [d for e, d in events if e == "health"]
    assert len(warned) == len(expected) >= 1
    if warned:
        saved = json.loads((run / "health.json").read_text())
        assert [w["peak"] for w in saved] == pytest.approx([w["peak"] for w in warned])
        assert "mean Q peaked" in warned[0]["message"]


def test_anchor_to_best_needs_the_selection_and_an_anchor():
    from insertkit.lastmile.training.config import TrainingError

    with pytest.raises(TrainingError, match=r"anchor_to_best.*select_episodes > 0 and sac.anchor_weight > 0"):
        tiny(anchor_to_best=True, select_episodes=2)
    with pytest.raises(TrainingError, match="anchor_to_best"):
        tiny(anchor_to_best=True, sac=dataclasses.replace(TINY, anchor_weight=1.0))
    tiny(anchor_to_best=True, select_episodes=2, sac=dataclasses.replace(TINY, anchor_weight=1.0))


@pytest.mark.slow
def test_anchor_to_best_moves_the_anchor_to_each_kept_checkpoint(tmp_path):
    """The ratchet: an anchor event exactly where selection.csv kept a checkpoint after the initial actor,
    and at the end the anchor acts as deploy_best's actor does."""
    from insertkit.lastmile.learned import LearnedLastMile

    cfg = tiny(
        steps=60,
        max_episode_steps=12,
        eval_episodes=0,
        intervene=0.0,
        select_episodes=1,
        anchor_to_best=True,
        sac=dataclasses.replace(TINY, anchor_weight=1.0),
    )
    events = []
    t = Trainer(cfg, tmp_path / "run", progress=lambda e, d: events.append((e, d)))
    t.run()
    sel = _rows(tmp_path / "run" / "selection.csv")
    kept = [int(r["episode"]) for r in sel if r["selected"] == "1" and r["episode"] != "0"]
    assert [d["episode"] for e, d in events if e == "anchor"] == kept
    assert kept, sel  # this run's seeds keep a checkpoint after the initial actor: the ratchet moved
    # The anchor is the initial actor when no checkpoint beat it, else the kept one: deploy_best's either way.
    actor = LearnedLastMile(tmp_path / "run" / "deploy_best")
    assert _deploy_best_episode(tmp_path / "run") == _best_episode(sel)
    online = ReplayBuffer.load(latest_checkpoint(tmp_path / "run" / "checkpoints") / "online.npz")
    state, plug = online.column("obs/state")[:20].copy(), online.column("obs/plug_type")[:20].copy()
    batch = {"state": torch.from_numpy(state), "plug_type": torch.from_numpy(plug)}
    held = t.agent.anchor_policy(t.agent.preprocess(batch))[0].numpy()
    deployed = np.stack(
        [actor.actor_action({"state": s, "plug_type": p}) for s, p in zip(state, plug, strict=True)]
    )
    np.testing.assert_allclose(held, deployed, atol=1e-5)


@pytest.mark.slow
def test_an_operator_can_take_over_training_episodes_within_the_curriculum(tmp_path):
    from insertkit.lastmile.training.teleop import (
        InterventionCurriculum,
        KeyboardSource,
        KeyEvent,
        ScriptedEvents,
    )

    # The deadman held from the first poll and never released: the operator pushes in on every step it may.
    keys = KeyboardSource(ScriptedEvents({0: [KeyEvent("space", True), KeyEvent("e", True)]}), speed=0.5)
    cur = InterventionCurriculum(((0, "whole"), (1, "approach"), (2, "none")), approach_gate=0.005)
    cfg = tiny(steps=40, max_episode_steps=10, eval_episodes=0, intervene=0.0, handoff=0.01)
    Trainer(cfg, tmp_path / "op", operator=keys, curriculum=cur).run()
    eps = _rows(tmp_path / "op" / "episodes.csv")
    steps = [int(r["intervention_steps"]) for r in eps]
    assert steps[0] == int(eps[0]["steps"])  # whole: every step
    assert 0 < steps[1] < int(eps[1]["steps"])  # approach: until 5 mm before the mouth
    assert all(s == 0 for s in steps[2:])  # none
    assert dataclasses.asdict(cur)["approach_gate"] == 0.005 and np.isfinite(float(eps[0]["tier3"]))


def test_truncate_rows_keeps_the_leading_rows_and_drops_a_torn_line(tmp_path):
    from insertkit.lastmile.training.runlog import append_csv, truncate_rows

    path = tmp_path / "episodes.csv"
    for i in range(5):
        append_csv(path, {"index": i, "tier3": 10.0 * i})
    with path.open("a") as f:
        f.write("5,")  # a kill mid-line
    assert truncate_rows(path, lambda r: int(r["index"]) < 9) == 5  # the torn row dropped
    assert truncate_rows(path, lambda r: int(r["index"]) < 3) == 3
    assert [r["index"] for r in _rows(path)] == ["0", "1", "2"]
    append_csv(path, {"index": 3, "tier3": 30.0})  # the resumed run appends under the same header
    assert path.read_text().splitlines()[0] == "index,tier3" and len(_rows(path)) == 4
