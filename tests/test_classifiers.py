"""The classifier recorder, the stage and success classifiers and the learned reward (issue 17 items 3, 4),
on real parts: the MuJoCo workcell, real rendered views, the tracker's real ResNet18-GN trunk."""

from __future__ import annotations

import json

import numpy as np
import pytest

from insertkit.board.depths import ENTRANCE_DEPTH
from insertkit.lastmile.training.stages import STAGES, stage_label

# A `search` episode from 2 mm (episode 0 of seed 0 seats at step 56) and a `geometric` one from an S2
# start (the plug tilted in the grasp): two boards, the stages from align to insert.
TINY = dict(
    episodes=2,
    recipes=("search", "geometric_s2"),
    handoff=0.002,
    max_steps=70,
    global_every=10,
    wrist_every=4,
)


@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    import torch

    from insertkit.lastmile.training.classify.record import RecordConfig, record_episodes

    torch.set_num_threads(1)
    out = tmp_path_factory.mktemp("classify") / "set"
    record_episodes(out, RecordConfig(**TINY))
    return out


@pytest.fixture(scope="module")
def dataset(recorded):
    from insertkit.lastmile.training.classify.record import EpisodeSet

    return EpisodeSet(recorded)


def test_the_recorder_labels_each_step_with_stage_label_of_the_true_tip(dataset):
    rows = dataset.episodes
    assert [r["recipe"] for r in rows] == ["search", "geometric_s2"]
    assert rows[0]["seated"], rows
    seen = set()
    for k, row in enumerate(rows):
        ep = dataset.episode(k)
        E = ENTRANCE_DEPTH[row["plug_type"]]
        want = [STAGES.index(stage_label(T, E)) for T in ep["priv_tip_in_port"]]
        assert ep["priv_stage"].tolist() == want
        seen |= set(want)
        T = len(ep["ft"])
        assert T == row["steps"] + 1 and ep["priv_tip_in_port"].shape == (T, 4, 4)
        # Views every n-th step and the last; features of the real trunk, not zeros.
        for key, n in (("global", 10), ("wrist", 4)):
            steps = ep[f"{key}_step"]
            assert steps.tolist() == sorted({*range(0, T, n), T - 1})
            assert len(ep[f"{key}_features"]) == len(steps) and np.abs(ep[f"{key}_features"]).max() > 0
        assert ep["global_features"].shape[1:] == (1, 512, 2, 2)
        assert ep["wrist_features"].shape[1:] == (3, 256, 2, 2)
    assert {STAGES.index("search"), STAGES.index("insert")} <= seen
    # The outcome is the simulator's event; a seated episode ends at the seat.
    for k, row in enumerate(rows):
        ep = dataset.episode(k)
        assert bool(ep["priv_seated"]) == (row["insertion"] == "correct")
        assert not ep["priv_seated"] or ep["priv_at_seat"][-1]


def test_a_rerun_resumes_and_other_settings_are_refused(recorded, dataset):
    from insertkit.lastmile.training.classify.record import (
        ClassifierDataError,
        RecordConfig,
        record_episodes,
    )

    before = (recorded / "episode-000001.npz").stat().st_mtime_ns
    manifest = record_episodes(recorded, RecordConfig(**TINY))  # nothing left to record
    assert len(manifest["episodes"]) == 2 and (recorded / "episode-000001.npz").stat().st_mtime_ns == before
    with pytest.raises(ClassifierDataError, match="other settings"):
        record_episodes(recorded, RecordConfig(**{**TINY, "max_steps": 71}))


def test_the_split_is_by_episode():
    from insertkit.lastmile.training.classify.record import ClassifierDataError, split_episodes

    train, val = split_episodes(40, 0.25, seed=3)
    assert len(val) == 10 and not set(train) & set(val) and sorted([*train, *val]) == list(range(40))
    assert split_episodes(40, 0.25, seed=3)[1].tolist() == val.tolist()  # seeded
    assert split_episodes(40, 0.25, seed=4)[1].tolist() != val.tolist()
    with pytest.raises(ClassifierDataError, match="record more episodes"):
        split_episodes(1, 0.25, 0)


def test_the_head_learns_a_separable_set_of_real_frames_beyond_chance(dataset):
    from insertkit.lastmile.training.classify.heads import FitConfig, fit_head, predict_proba
    from insertkit.lastmile.training.classify.stage import stage_frames

    # Which of the two boards a global view shows: separable, and not by chance (held-out frames).
    xs = [stage_frames(dataset, np.array([k]))[0] for k in (0, 1)]
    x = np.concatenate(xs)
    y = np.concatenate([np.full(len(v), k) for k, v in enumerate(xs)])
    test = np.arange(len(y)) % 2 == 1
    head = fit_head(x[~test], y[~test], 2, FitConfig(epochs=15))
    acc = np.mean(predict_proba(head, x[test]).argmax(-1) == y[test])
    assert acc >= 0.9, acc
    # The same inputs and seed give the same head.
    again = fit_head(x[~test], y[~test], 2, FitConfig(epochs=15))
    assert np.array_equal(predict_proba(again, x[test]), predict_proba(head, x[test]))


def test_the_stage_model_splits_by_episode_and_embeds_a_rendered_view_in_256_d(dataset, tmp_path):
    from insertkit.lastmile.training.classify.heads import FitConfig
    from insertkit.lastmile.training.classify.stage import (
        StageFitConfig,
        StageModel,
        fit_stages,
        save_stage_model,
    )
    from insertkit.sim.workcell import Workcell
    from insertkit.sim.world import GLOBAL_CAMERA, WorldOptions

    config = StageFitConfig(validation_fraction=0.5, fit=FitConfig(epochs=5))
    head, m = fit_stages(dataset, config)
    assert sorted(m["train_episodes"] + m["validation_episodes"]) == [0, 1]
    assert np.sum(m["confusion"]["counts"]) == m["validation_frames"] > 0
    save_stage_model(tmp_path / "stages", head, dataset, m, config)
    meta = json.loads((tmp_path / "stages" / "manifest.json").read_text())
    assert meta["inputs"]["global_view"]["image_size"] == 224 and meta["outputs"]["stages"] == list(STAGES)
    model = StageModel(tmp_path / "stages")
    assert model.view.zoom == 1 and model.view.size == 224  # the whole view, as the set was recorded
    from insertkit.board.config import random_trial

    cell = Workcell(random_trial(np.random.default_rng(1), "sfp"), 0, WorldOptions(overview_size=(224, 224)))
    view = cell.render(GLOBAL_CAMERA, 224, 224)
    cell.close()
    z = model.embed(view)
    assert z.shape == (256,) and z.dtype == np.float32 and np.all(z >= 0) and z.any()  # ReLU units
    assert model.stage(view) in STAGES


class _DeployOnly(dict):
    """An observation that fails on any key but the deploy inputs the success classifier may read."""

    def __getitem__(self, key):
        from insertkit.lastmile.training.classify.success import DEPLOY_KEYS

        if key not in DEPLOY_KEYS:
            raise AssertionError(f"the success classifier read {key!r}")
        return super().__getitem__(key)


def _always_seated(dataset, path):
    """A saved success model whose head says seated whatever it sees."""
    import torch

    from insertkit.lastmile.training.classify.heads import FitConfig, fit_head
    from insertkit.lastmile.training.classify.success import (
        SuccessFitConfig,
        save_success_model,
        success_frames,
    )

    x, y, _ = success_frames(dataset, np.array([0, 1]), 4)
    head = fit_head(x, y.astype(np.int64), 2, FitConfig(epochs=1))
    with torch.no_grad():
        head.net[-1].weight.zero_()
        head.net[-1].bias.copy_(torch.tensor([-50.0, 50.0]))
    save_success_model(path, head, dataset, {}, SuccessFitConfig(fit=FitConfig(epochs=1)))
    return path


def test_the_success_fit_reports_precision_recall_and_the_reward_against_the_event(dataset):
    from insertkit.lastmile.training.classify.heads import FitConfig
    from insertkit.lastmile.training.classify.success import (
        SuccessFitConfig,
        evaluate_success,
        fit_success,
        success_frames,
    )

    _, y, ep = success_frames(dataset, np.array([0, 1]), 4)
    # Positives only at the seat of seated episodes, never before it.
    for k in (0, 1):
        e = dataset.episode(k)
        T = e["priv_tip_in_port"][e["wrist_step"]]
        near = (T[:, 2, 3] >= -0.0005) & (np.hypot(T[:, 0, 3], T[:, 1, 3]) < 0.002)
        assert y[ep == k].tolist() == (near & e["priv_seated"]).tolist()
    assert y[ep == 0].any() and not y[ep == 0].all()
    config = SuccessFitConfig(validation_fraction=0.5, fit=FitConfig(epochs=5, seed=1))
    head, m = fit_success(dataset, config)  # seed 1 trains on the seated episode
    assert m["train_episodes"] == [0] and m["validation_episodes"] == [1]
    full = evaluate_success(head, dataset, np.array([0, 1]), config)
    r = full["reward"]
    assert r["seated_episodes"] + r["failed_episodes"] == 2
    assert r["agreement"] == np.mean([row["seated"] == row["fired"] for row in full["per_episode"]])
    assert r["false_positives"] == sum(row["fired"] and not row["seated"] for row in full["per_episode"])


def test_reward_classifier_replaces_the_event_and_reads_deploy_inputs_only(dataset, tmp_path):
    from insertkit.lastmile.learned import KINDS, BaseConfig, Featurizer
    from insertkit.lastmile.training.classify.success import SuccessDetector, SuccessRewardEnv
    from insertkit.lastmile.training.config import TrainConfig, TrainingError
    from insertkit.lastmile.training.rollout import Rollout
    from insertkit.sim.env import LastMileConfig

    model = _always_seated(dataset, tmp_path / "yes")
    env_config = LastMileConfig(image_size=64, handoff=0.01, max_steps=6)
    runs = {}
    for reward in ("sim", "classifier"):
        rollout = Rollout(env_config, (0.0003, 0.005))
        if reward == "classifier":
            rollout.env = SuccessRewardEnv(rollout.env, SuccessDetector(model))
        feat = Featurizer(KINDS["residual_sac"], BaseConfig())
        runs[reward] = rollout.episode(0, lambda x: np.zeros(6), feat, seed=5)
        rollout.close()
    sim, clf = runs["sim"], runs["classifier"]
    # Nothing is seated 1 cm before the mouth: the simulator pays no bonus in 6 steps; the classifier that
    # always says seated pays it at its second frame (confirm 2: the reset's and the first step's) and ends.
    assert sim.steps == 6 and sim.insertion == "none" and sim.ret < 10
    assert clf.steps == 1 and clf.transitions[-1][4] is True  # terminated by the verdict
    assert clf.transitions[-1][2] == pytest.approx(sim.transitions[0][2] + 75.0, abs=1e-6)
    assert clf.insertion == "none"  # the simulator's own outcome is still what an evaluation counts
    # The detector reads the images, the F/T and the plug type, nothing else of an observation.
    det = SuccessDetector(model)
    rng = np.random.default_rng(0)
    obs = {
        "images": rng.integers(0, 255, (3, 64, 64, 3), dtype=np.uint8),
        "ft": np.zeros(6),
        "tcp_pose": np.zeros(7),
        "plug_type": 0,
    }
    assert det.update(_DeployOnly(obs)) is False and det.update(_DeployOnly(obs)) is True
    # Online, at every step of a fresh episode, against the simulator's event: a bonus paid 1 cm before
    # the mouth is a false positive and premature (the true tip is not at the seat).
    from insertkit.lastmile.training.classify.record import RecordConfig
    from insertkit.lastmile.training.classify.success import evaluate_online

    online = evaluate_online(
        SuccessDetector(model), RecordConfig(episodes=1, recipes=("search",), handoff=0.01, max_steps=4)
    )
    row = online["per_episode"][0]
    assert row["fired"] and row["fired_step"] == 1 and row["fired_at_seat"] is False and not row["seated"]
    assert online["reward"]["false_positives"] == 1 == online["reward"]["premature"]
    with pytest.raises(TrainingError, match="success_model"):
        TrainConfig(reward="classifier")
    with pytest.raises(TrainingError, match="sim or classifier"):
        TrainConfig(reward="oracle")


def test_bad_input_is_one_line_and_exit_2(tmp_path, capsys):
    from insertkit.tools.cli import main

    for argv, words in (
        (
            ["classify", "stages", "--data", str(tmp_path), "--out", str(tmp_path / "m")],
            "no classifier episode",
        ),
        (["classify", "record", "--out", str(tmp_path), "--recipes", "teleport"], "recipes"),
        (["train", "--reward", "classifier"], "success_model"),
    ):
        with pytest.raises(SystemExit) as e:
            main(argv)
        err = capsys.readouterr().err.strip()
        assert e.value.code == 2 and len(err.splitlines()) == 1 and words in err, err


def test_the_cli_fits_both_models_on_a_recorded_set(recorded, tmp_path, capsys):
    from insertkit.tools.cli import main

    main(["classify", "stages", "--data", str(recorded), "--out", str(tmp_path / "s"), "--epochs", "3",
          "--validation", "0.5", "--json", str(tmp_path / "s.json")])  # fmt: skip
    main(["classify", "success", "--data", str(recorded), "--out", str(tmp_path / "w"), "--epochs", "3",
          "--validation", "0.5", "--seed", "1", "--json", str(tmp_path / "w.json")])  # fmt: skip
    out = capsys.readouterr().out
    assert "validation accuracy" in out and "confusion" in out and "reward agreement" in out
    stages = json.loads((tmp_path / "s.json").read_text())
    assert len(stages["confusion"]["counts"]) == len(STAGES)
    success = json.loads((tmp_path / "w.json").read_text())
    assert {"frames", "episodes", "reward"} <= set(success)
    for name in ("s", "w"):
        meta = json.loads((tmp_path / name / "manifest.json").read_text())
        assert meta["inputs"] and meta["metrics"] and (tmp_path / name / "head.pt").is_file()


def test_the_zoomed_global_view_is_a_crop_around_the_plug_of_a_larger_render():

    from insertkit.calib.global_camera import SIDE_CAMERA, GlobalView, crop_around, render_global
    from insertkit.sim.env import LastMileConfig, LastMileEnv

    image = np.arange(10 * 12).reshape(10, 12, 1).astype(np.uint8)
    assert crop_around(image, 6, 5, 4)[0, 0, 0] == image[3, 4, 0]
    assert crop_around(image, -50, 99, 4)[0, 0, 0] == image[6, 0, 0]  # shifted inside, never cut
    env = LastMileEnv(LastMileConfig(image_size=16, handoff=0.01))
    obs, _ = env.reset(seed=3)
    cell, view = env.cell, GlobalView(size=32, zoom=3)
    crop = render_global(cell, obs["tcp_pose"], view)
    whole = cell.render("global", 96, 96)
    env_tip = cell.world_T_tip()[:3, 3]
    u, v = SIDE_CAMERA.project(env_tip, 96)
    env.close()
    # The crop is a window of the 3x render, and the (true) plug tip is inside it.
    hits = [
        (r, c)
        for r in range(0, 96 - 31)
        for c in range(0, 96 - 31)
        if np.array_equal(whole[r : r + 32, c : c + 32], crop)
    ]
    assert hits, "the zoomed view is not a window of the larger render"
    r, c = hits[0]
    assert c <= u < c + 32 and r <= v < r + 32, (u, v, hits[0])


def test_a_policy_ends_the_staged_last_mile_on_the_success_verdict(dataset, tmp_path):
    """`DoneWhenSeated`: the classifier's verdict as the policy's own done (no insertion event needed)."""
    from insertkit.board.config import load_trials
    from insertkit.episodes.staged import StagedConfig, StagedPolicy
    from insertkit.lastmile import registry
    from insertkit.lastmile.training.classify.success import DoneWhenSeated, SuccessDetector
    from insertkit.sim.workcell import Workcell
    from tests.conftest import SAMPLE_CONFIG

    detector = SuccessDetector(_always_seated(dataset, tmp_path / "yes"))
    cell = Workcell(load_trials(SAMPLE_CONFIG).trials[0], seed=3)
    try:
        config = StagedConfig(
            lastmile="search", estimator="truth", plug_pose="truth", handoff=0.01, time_cap=5.0
        )
        policy = StagedPolicy(config)
        policy.lastmile = DoneWhenSeated(registry.create("search"), detector)
        assert policy.insert(cell)
        last = policy.diagnostics["lastmile"]
        # confirm 2: seated at the second observation; the search finish alone would run to the event
        assert last["policy_done"] and last["steps"] == 2 and not cell.done
    finally:
        cell.close()
