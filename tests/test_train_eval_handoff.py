"""The ladder's handoffs (`--eval-handoff`): by default each rung runs in the staged pipeline with the
deployable estimators (the learned tracker and the wrist-image plug pose), as `insertkit episode --policy
NAME` does; the privileged env handoff is an opt-in and labelled; a resume may switch between them.

Real parts: the MuJoCo workcell, the tracker's learned detector, a tiny trained actor. One staged episode
of a few seconds (1 cm handoff, 1.5 s time cap) is the bulk of this file's ~30 s."""

import json

import numpy as np
import pytest

from insertkit.episodes.rungs import StagedRungs
from insertkit.lastmile.learned import STATE_DIM, LearnedLastMile
from insertkit.lastmile.training.config import EVAL_SEED_OFFSET, TrainConfig, TrainingError
from insertkit.lastmile.training.ladder import AXIAL_BASE_DEPLOY, ladder_trials, staged_plugin
from insertkit.lastmile.training.rollout import episode_seed
from insertkit.lastmile.training.train import Trainer
from insertkit.tools.cli import main
from tests.test_train import tiny

PRIVILEGED = ["port truth", "plug truth"]


def selection_cfg(**kw):
    """One online episode, no ladder, one held-out selection trial per checkpoint."""
    return tiny(steps=1, max_episode_steps=10, warmup_steps=100, eval_episodes=0, select_episodes=1, **kw)


def deploy_cfg(**kw):
    return tiny(**{"eval_handoff": "deploy", "eval_episodes": 1, "steps": 1, **kw})


def test_the_default_ladder_is_staged_with_the_deployable_estimators_on_the_envs_boards(tmp_path):
    assert TrainConfig().eval_handoff == "deploy"
    cfg = deploy_cfg(ladder_rungs=("axial_base",))
    events = []
    trainer = Trainer(
        cfg, tmp_path / "run", staged=StagedRungs(), progress=lambda e, d: events.append((e, d))
    )
    lad = trainer.ladder()
    assert ("eval_episode", {"rung": "axial_base", "done": 1, "n": 1}) in events  # seconds each: progress
    row = lad["axial_base"]
    # What the staged pipeline recorded it ran: the tracker and the vision plug pose, nothing privileged.
    assert (row["estimator"], row["plug_pose"], row["lastmile"]) == ("tracker", "vision", "residual_sac")
    assert row["eval_handoff"] == "deploy" and row["privileged"] == [] and lad["privileged"] == []
    assert lad["eval_handoff"] == "deploy" and "staged pipeline" in lad["handoff"]
    assert row["n"] == 1 and row["aborted"] == 0 and row["seconds_per_episode"] > 0
    # Both handoffs start on the same boards: the staged rung's trial is the env's episode board.
    seed = cfg.seed + EVAL_SEED_OFFSET
    trainer.rollout.env.reset(seed=episode_seed(seed, 0))
    assert trainer.rollout.env.cell.trial.board == ladder_trials(cfg, seed)[0].board
    trainer.rollout.close()


def test_the_axial_base_rung_deploys_the_base_alone(tmp_path):
    """The staged axial_base rung runs the `residual_sac` plugin on an actor whose output is exactly 0,
    so its action is the base descent's (`AxialBase`), not a trained residual's."""
    trainer = Trainer(deploy_cfg(ladder_rungs=("axial_base",)), tmp_path / "run", staged=StagedRungs())
    base = LearnedLastMile(trainer._export_axial_base())
    assert (
        base.path.name == AXIAL_BASE_DEPLOY and base.kind.name == "residual_sac" and base.featurizer.residual
    )
    rng = np.random.default_rng(0)
    x = {"state": rng.normal(size=STATE_DIM).astype(np.float32), "plug_type": 1}
    assert np.array_equal(base.actor_action(x), np.zeros(6))
    # Every other rung runs what it is named for: the plugin itself (with the prior's options on the
    # prior policy's rung), or the kind's plugin on the actor of that stage.
    cfg = deploy_cfg(prior_policy="search", prior_options=(("follow_gain", 0.0),))
    run = tmp_path / "run"
    assert staged_plugin(cfg, run, "geometric") == ("geometric", ())
    assert staged_plugin(cfg, run, "search") == ("search", (("follow_gain", 0.0),))
    assert staged_plugin(cfg, run, "trained") == ("residual_sac", (("path", str(run / "deploy")),))
    assert staged_plugin(cfg, run, "initial") == ("residual_sac", (("path", str(run / "deploy_initial")),))


def test_a_deploy_ladder_needs_the_staged_pipeline_and_a_broken_rung_is_not_a_zero(tmp_path):
    with pytest.raises(TrainingError, match=r"eval_handoff 'deploy'.*StagedRungs"):
        Trainer(deploy_cfg(), tmp_path / "a")
    with pytest.raises(TrainingError, match="eval_handoff"):
        TrainConfig(eval_handoff="truth")
    # No deploy/ in the folder: every staged episode aborts, which is an error naming why, not 0/1 seated.
    trainer = Trainer(deploy_cfg(ladder_rungs=("trained",)), tmp_path / "b", staged=StagedRungs())
    with pytest.raises(TrainingError, match=r"every staged episode aborted.*deploy"):
        trainer.ladder()


def test_the_cli_labels_a_privileged_ladder_a_resume_may_switch_and_an_unknown_handoff_is_refused(
    tmp_path, capsys
):
    run = tmp_path / "run"
    args = [
        "train", "--policy", "residual_sac", "--handoff", "0.01", "--steps", "1", "--max-episode-steps", "10",
        "--utd", "1", "--critics", "2", "--batch", "8", "--image-size", "16", "--rungs", "axial_base",
        "--logdir", str(run),
    ]  # fmt: skip
    main([*args, "--eval-episodes", "1", "--eval-handoff", "privileged"])
    out = " ".join(capsys.readouterr().out.split())  # rich wraps long lines
    assert "ladder: privileged handoffs" in out and "privileged: port truth, plug truth" in out
    lad = json.loads((run / "ladder.json").read_text())
    assert lad["eval_handoff"] == "privileged" and lad["axial_base"]["privileged"] == PRIVILEGED
    episodes = (run / "episodes.csv").read_text()
    # The finished run resumed with the default (deploy) ladder: nothing is trained again, the switch is
    # said, ladder.json is replaced and says which handoffs it ran.
    main([*args, "--eval-episodes", "0"])
    out = " ".join(capsys.readouterr().out.split())
    assert "ladder: deploy handoffs (this folder's last ladder ran privileged)" in out
    lad = json.loads((run / "ladder.json").read_text())
    assert lad["eval_handoff"] == "deploy" and lad["privileged"] == [] and "axial_base" not in lad
    assert (run / "episodes.csv").read_text() == episodes
    with pytest.raises(SystemExit) as e:
        main([*args, "--eval-handoff", "truth"])
    err = capsys.readouterr().err.strip()
    assert e.value.code == 2 and "\n" not in err and "eval_handoff" in err and "deploy" in err


def test_the_checkpoint_selection_is_labelled_privileged_and_an_older_selection_csv_still_resumes(tmp_path):
    """The held-out selection runs privileged handoffs whatever the ladder's: its CSV rows, its events
    and ladder.json say so; a selection.csv from before the column takes rows without it."""
    from insertkit.lastmile.training.ladder import select_checkpoint

    cfg = selection_cfg(eval_handoff="deploy")
    run = tmp_path / "run"
    events = []
    trainer = Trainer(cfg, run, progress=lambda e, d: events.append((e, d)))  # no episodes: no staged needed
    lad = trainer.run()["ladder"]
    assert lad["selection"] == {"eval_handoff": "privileged", "privileged": PRIVILEGED}
    assert all(d["privileged"] == PRIVILEGED for e, d in events if e == "select")
    rows = (run / "selection.csv").read_text().splitlines()
    assert rows[0].split(",")[-1] == "privileged" and all(
        r.endswith("port truth; plug truth") for r in rows[1:]
    )
    old = [",".join(r.split(",")[:-1]) for r in rows]  # the file as a run from before the column wrote it
    (run / "selection.csv").write_text("\r\n".join(old) + "\r\n")
    select_checkpoint(cfg, run, trainer.rollout, "deploy", 9, 99, None, lambda e, d: None)
    new = (run / "selection.csv").read_text().splitlines()
    assert new[0] == old[0] and len(new) == len(old) + 1 and new[-1].startswith("9,99,")


def test_a_deploy_selection_runs_its_checkpoints_through_the_staged_pipeline(tmp_path):
    """`select_handoff="deploy"`: each checkpoint's held-out trials run in the staged pipeline (the tracker,
    the wrist-image plug pose), so the row, the event and ladder.json read no ground truth, and the trials
    are the env's boards of the selection's stream; without the pipeline handed in, the error names the
    field and the way out."""
    from insertkit.lastmile.training.config import SELECT_SEED_OFFSET

    cfg = selection_cfg(select_handoff="deploy")
    with pytest.raises(TrainingError, match=r"select_handoff 'deploy'.*StagedRungs.*'privileged'"):
        Trainer(cfg, tmp_path / "nostaged")
    with pytest.raises(TrainingError, match="select_handoff 'truth' is not known"):
        TrainConfig(select_handoff="truth")
    run, events = tmp_path / "run", []
    trainer = Trainer(cfg, run, staged=StagedRungs(), progress=lambda e, d: events.append((e, d)))
    # The selection's board is the env's first board of the selection stream, as a privileged one would be.
    seed = cfg.seed + SELECT_SEED_OFFSET
    trainer.rollout.env.reset(seed=episode_seed(seed, 0))
    assert trainer.rollout.env.cell.trial.board == ladder_trials(cfg, seed, 1)[0].board
    out = trainer.run()
    lad = out["ladder"]
    selects = [d for e, d in events if e == "select"]
    assert len(selects) == 2 and all(d["privileged"] == [] for d in selects)  # initial, then the checkpoint
    assert (
        len(out["best"]["trial_scores"]) == 1 and out["best"]["trial_scores"][0] == out["best"]["mean_total"]
    )
    assert [d["margin_se"] for d in selects] == [None, None]  # a first selection; then one trial: no spread
    # Ties go to the challenge's total (Tier 3 saturates at 75 for a seat): it is in every row.
    assert all(0 < d["mean_total"] <= 100 for d in selects)
    assert [d["done"] for e, d in events if e == "eval_episode" and d["rung"] == "select"] == [1, 1]
    assert lad["selection"] == {"eval_handoff": "deploy", "privileged": []}
    rows = (run / "selection.csv").read_text().splitlines()
    assert rows[0].split(",")[-1] == "privileged" and all(r.endswith(",") for r in rows[1:])
    assert "mean_total" in rows[0].split(",") and "trial_scores" not in rows[0]


def test_the_cli_selects_from_staged_handoffs_at_every_checkpoint_it_is_told(tmp_path, capsys):
    """`--select-handoff deploy --checkpoint-every 1`: a selection per episode, each through the staged
    pipeline and printed so, with its paired gain over the best; the online handoff's noise flags and the
    margin reach the run's config; a handoff the trainer does not know is one line and exit 2."""
    run = tmp_path / "run"
    args = [
        "train", "--policy", "residual_sac", "--handoff", "0.01", "--steps", "20", "--max-episode-steps", "10",
        "--utd", "1", "--critics", "2", "--batch", "8", "--image-size", "16", "--eval-episodes", "0",
        "--intervene", "0", "--select-episodes", "2", "--logdir", str(run),
    ]  # fmt: skip
    noise = ["--handoff-noise", "0.0002", "--inhand-noise", "0.0001,0.002"]  # the deploy's error, say
    main([*args, "--select-handoff", "deploy", "--checkpoint-every", "1", "--select-margin", "1", *noise])
    out = " ".join(capsys.readouterr().out.split())
    assert out.count(" SE paired") == 2  # every selection after the first is compared trial by trial
    saved = json.loads((run / "config.json").read_text())
    assert saved["handoff_noise"] == 0.0002 and saved["inhand_noise"] == [0.0001, 0.002]
    assert saved["select_margin"] == 1.0
    rows = (run / "selection.csv").read_text().splitlines()[1:]
    assert [r.split(",")[0] for r in rows] == ["0", "1", "2"]  # the initial actor, then every episode
    assert out.count("(staged, deploy inputs)") == 3 and "privileged: port truth" not in out
    assert out.count(", mean total ") == 3
    with pytest.raises(SystemExit) as e:
        main([*args, "--select-handoff", "truth", "--logdir", str(tmp_path / "other")])
    err = capsys.readouterr().err.strip()
    assert e.value.code == 2 and "\n" not in err and "select_handoff" in err and "privileged" in err


def test_a_tie_on_seats_needs_a_paired_gain_beyond_the_margin():
    """The same trials at every checkpoint make the tie-break paired: the gain in standard errors of the
    per-trial differences decides, and more seats always win."""
    from insertkit.lastmile.training.ladder import paired_margin_se, wins_selection

    best = {"full": 20, "mean_total": 98.0}
    assert paired_margin_se([98.1, 97.9, 98.3], [98.0, 98.0, 98.0]) == pytest.approx(0.1 / (0.2 / np.sqrt(3)))
    assert (
        paired_margin_se([1.0, 2.0], [0.0, 1.0]) == np.inf and paired_margin_se([1.0, 2.0], [1.0, 2.0]) == 0
    )
    assert paired_margin_se([1.0, 2.0], None) is None and paired_margin_se([1.0, 2.0], [1.0]) is None
    noisy = {"full": 20, "mean_total": 98.004}  # the +0.004 winner of 2026-12-25
    assert wins_selection(noisy, best, "mean_total", 0.0, 0.05)  # margin 0: any gain, as before
    assert not wins_selection(noisy, best, "mean_total", 1.0, 0.05)
    assert wins_selection(noisy, best, "mean_total", 1.0, 1.5)
    assert wins_selection(noisy, best, "mean_total", 1.0, None)  # no paired trials: the plain comparison
    assert wins_selection({"full": 21, "mean_total": 90.0}, best, "mean_total", 5.0, -3.0)
    assert not wins_selection({"full": 19, "mean_total": 99.0}, best, "mean_total", 0.0, 9.0)
    with pytest.raises(TrainingError, match="select_margin"):
        TrainConfig(select_margin=-1.0)
