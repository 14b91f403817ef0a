"""The stage-aware global observer as an input of a learned kind (issue 17 item 3): the fixed global
camera's view through a frozen stage model, the embedding the learner stores, the deployed actor that
holds the model and reads the raw view, and the executor that renders the view the policy names.

The stage model here is a real one of the real trunk with an unfitted (seeded) head: what is tested is the
plumbing, which a fitted head does not change (its figures: docs/experiments/2026-12-17-classifiers.md)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from insertkit.calib.global_camera import GlobalView, render_global
from insertkit.lastmile.learned import KINDS, Featurizer, LearnedLastMile
from insertkit.lastmile.training.rollout import Rollout, training_handoff
from insertkit.lastmile.training.train import Trainer, TrainingError
from insertkit.sim.env import LastMileConfig
from tests.test_train import tiny


@pytest.fixture(scope="module")
def stage_model_dir(tmp_path_factory):
    from insertkit.lastmile.training.classify.heads import FitConfig, Head, save_model
    from insertkit.lastmile.training.classify.stage import KIND
    from insertkit.lastmile.training.classify.trunks import GLOBAL_TRUNK, FrameFeatures

    root = tmp_path_factory.mktemp("stages")
    trunk = {"sha256": FrameFeatures(GLOBAL_TRUNK, 1).sha256()}
    view = {"camera": "global", "image_size": 224, "zoom": 1, "lookahead_m": 0.05, "trunk": trunk}
    manifest = {"inputs": {"global_view": view}, "outputs": {"embedding_dim": 256}}
    save_model(root, Head(2048, 4, 256, seed=0), KIND, manifest, FitConfig())
    return root


def test_the_deployed_actor_embeds_the_global_view_as_the_learner_did(
    stage_model_dir, tmp_path, one_torch_thread
):
    # residual=False: the actor's output depends on its inputs from the start (a residual starts at zero).
    cfg = tiny(residual=False, global_model=str(stage_model_dir), max_episode_steps=3)
    trainer = Trainer(cfg, tmp_path)
    assert trainer.rollout.env.config.global_view == GlobalView(224, 1, 0.05)
    agent = trainer._agent()
    deploy = trainer.export("deploy", agent, stage="initial")
    meta = json.loads((deploy / "policy.json").read_text())
    assert meta["global_view"] == {"size": 224, "zoom": 1, "lookahead": 0.05}
    actor = LearnedLastMile(deploy)
    assert actor.global_view == GlobalView(224, 1, 0.05)

    rollout, feat = trainer.rollout, Featurizer(KINDS["residual_sac"], cfg.base, residual=False)
    obs, _ = rollout.env.reset(seed=5)
    assert obs["global"].shape == (224, 224, 3) and obs["global"].dtype == np.uint8
    feat.reset(training_handoff(rollout.env, np.random.default_rng(0), cfg.inhand_noise))
    truth = np.eye(4)
    learner_x = rollout._inputs(feat, obs, truth, use_features=True)
    deploy_x = rollout._inputs(feat, obs, truth, use_features=False)
    # The learner stores the embedding (float16, like trunk features); the deployed actor gets the view.
    assert (
        learner_x["stage"].shape == (256,)
        and learner_x["stage"].dtype == np.float16
        and "global" not in learner_x
    )
    assert deploy_x["global"] is obs["global"] and "stage" not in deploy_x
    a_learner = agent.act(learner_x, deterministic=True)
    a_deploy = actor.actor_action(deploy_x)
    assert np.allclose(a_learner, a_deploy, atol=2e-3), (a_learner, a_deploy)
    # The view is an input: another view moves the action.
    other = dict(deploy_x, **{"global": np.full_like(obs["global"], 255)})
    assert not np.allclose(actor.actor_action(other), a_deploy, atol=1e-4)
    with pytest.raises(Exception, match=r"\(224, 224, 3\) global view"):
        actor.actor_action(dict(deploy_x, **{"global": obs["global"][:100]}))
    rollout.close()


def test_the_prior_is_keyed_by_the_stage_model_and_a_demo_folder_is_refused(stage_model_dir, tmp_path):
    from insertkit.lastmile.training.prior import prior_inputs

    cfg = tiny(global_model=str(stage_model_dir))
    assert "stage_model_sha256" not in prior_inputs(cfg, None, None, None)
    assert prior_inputs(cfg, None, None, None, "abc")["stage_model_sha256"] == "abc"
    with pytest.raises(TrainingError, match="no global camera views"):
        Trainer(cfg, tmp_path / "run", prior=tmp_path)
    from insertkit.lastmile.training.classify.heads import ClassifierModelError

    with pytest.raises(ClassifierModelError, match="insertkit classify stages"):
        Trainer(tiny(global_model=str(tmp_path / "missing")), tmp_path / "run2")


def test_a_stage_function_needs_the_view_rendered():
    with pytest.raises(ValueError, match="global_view"):
        Rollout(LastMileConfig(image_size=16), (0.0, 0.0), stage_fn=lambda view: np.zeros(256))


def test_the_executor_renders_the_view_the_policy_names():
    from insertkit.board.config import random_trial
    from insertkit.lastmile.interface import LastMileExecutor
    from insertkit.robot_io import robot_view
    from insertkit.sim.workcell import Workcell

    cell = Workcell(random_trial(np.random.default_rng(2), "sc"), 0)
    handoff = _handoff(cell)
    view = GlobalView(size=48, zoom=3)
    with_view = LastMileExecutor(robot_view(cell), handoff, 16, global_view=view).observe()
    assert "global" in with_view and len(with_view) == 6
    expected = render_global(cell, with_view["tcp_pose"], view)
    assert np.array_equal(with_view["global"], expected) and expected.shape == (48, 48, 3)
    plain = LastMileExecutor(robot_view(cell), handoff, 16).observe()
    assert "global" not in plain and len(plain) == 5
    with pytest.raises(KeyError, match="no key 'global'"):
        plain["global"]
    cell.close()


def test_the_fallback_names_the_view_its_learned_part_reads(stage_model_dir, tmp_path):
    from insertkit.lastmile.fallback import Fallback

    cfg = tiny(residual=True, global_model=str(stage_model_dir))
    trainer = Trainer(cfg, tmp_path)
    deploy = trainer.export("deploy", trainer._agent(), stage="initial")
    trainer.rollout.close()
    chain = Fallback(first="residual_sac", path=str(deploy))
    assert chain.global_view == GlobalView(224, 1, 0.05)
    assert Fallback(first="search", then="geometric").global_view is None


def _handoff(cell):
    from insertkit.api import Handoff

    T = cell.world_T_tcp()
    return Handoff(
        standoff=0.01,
        world_T_tcp=T,
        world_T_port=T,
        port_cov=np.eye(6),
        tcp_T_tip=np.eye(4),
        entrance_depth=0.005,
        plug_type=cell.plug_type,
    )
