"""Priors for the learned last mile: demonstrations recorded by the teacher and labelled, image kinds
with stored trunk features, the warm start (the actor cloned from the prior, the critic fitted to it),
expert and plugin priors recorded as actor outputs, and the prior cache keyed by its inputs.

Real parts: the MuJoCo workcell, the privileged teacher's demonstrations, tiny networks (`tiny` in
tests/test_train.py)."""

import dataclasses
import json

import numpy as np
import pytest
import torch

from insertkit.geometry_ctrl.teacher import PrivilegedTeacher
from insertkit.lastmile.learned import KINDS, BaseConfig, Featurizer, LearnedLastMile
from insertkit.lastmile.rl.nets import TinyConvTrunk
from insertkit.lastmile.training.demos import DemoConfig, record_demos
from insertkit.lastmile.training.prior import prior_from_demos
from insertkit.lastmile.training.rewards import label_transitions
from insertkit.lastmile.training.train import Trainer, TrainingError
from tests.test_train import TINY, tiny


@pytest.fixture(scope="module")
def demos(tmp_path_factory):
    from insertkit.board.config import random_trial

    rng = np.random.default_rng(12)
    trials = [random_trial(rng, ("sfp", "sc")[i % 2], name=f"trial_{i + 1}") for i in range(2)]
    out = tmp_path_factory.mktemp("demos")
    record_demos(trials, out, PrivilegedTeacher, seed=30, config=DemoConfig(handoff=0.01, image_size=16))
    return out


def test_prior_from_demonstrations_keeps_every_transition_labelled(demos):
    from insertkit.lastmile.training.demos import DemoSet

    ds = DemoSet(demos)
    cfg = tiny("gt_pose")
    prior = prior_from_demos(demos, cfg.kind, cfg.base, cfg.is_residual, cfg.env_config().action_scale)
    assert len(prior) == len(ds)
    expected = np.concatenate(
        [
            label_transitions(
                t["priv"]["tip_in_port"],
                t["priv"]["next_tip_in_port"],
                t["obs"]["plug_type"],
                [("none", "correct", "wrong")[int(v)] for v in t["priv"]["insertion"]],
                t["terminated"],
            )
            for t in ds.transitions()
        ]
    )
    np.testing.assert_allclose(np.sort(prior.column("reward")), np.sort(expected), rtol=1e-6)
    assert prior.column("terminated").sum() == 2  # both episodes end seated
    assert set(np.unique(prior.column("obs/plug_type"))) == {0, 1}
    gt = prior.column("obs/gt")
    assert np.all(np.isfinite(gt)) and np.abs(gt[:, :3]).max() < 3  # port within 15 cm of the TCP
    rc = tiny("residual_sac")
    residual = prior_from_demos(demos, rc.kind, rc.base, True, rc.env_config().action_scale)
    assert np.all(np.abs(residual.column("action")) <= 1.0)


def test_image_kinds_store_trunk_features_and_bc_trains(demos, tmp_path):
    trunk = TinyConvTrunk(8)
    cfg = tiny("bc_probe", steps=100, eval_episodes=1)
    trainer = Trainer(cfg, tmp_path / "bc", prior=demos, trunk=trunk, trunk_channels=8)
    assert trainer.prior.column("obs/features").dtype == np.float16
    trainer.run()
    rows = (tmp_path / "bc" / "learner.csv").read_text().splitlines()
    header = rows[0].split(",")
    first, last = (dict(zip(header, r.split(","), strict=True)) for r in (rows[1], rows[-1]))
    assert float(last["bc_loss"]) < float(first["bc_loss"])
    assert "val_rms_mm" in header
    deployed = LearnedLastMile(tmp_path / "bc" / "deploy")
    assert deployed.kind.name == "bc_probe" and deployed.image_size == 16


def _prior_mse(agent, prior):
    from insertkit.lastmile.rl.sac import to_torch

    b = to_torch(prior.gather(np.arange(len(prior))))
    with torch.no_grad():
        det = agent.actor.deterministic(agent.encoder(agent.preprocess(b["obs"])))
    return float((det - b["action"].float()).square().mean())


def _prior_q(agent, prior):
    from insertkit.lastmile.rl.sac import to_torch

    b = to_torch(prior.gather(np.arange(len(prior))))
    with torch.no_grad():
        z = agent.encoder(agent.preprocess(b["obs"]))
        q = agent.critic(torch.cat([z, b["action"].float()], -1)).mean(0)
    return q.numpy(), b["terminated"].numpy().astype(bool)


def test_warm_start_clones_the_prior_into_the_actor_and_fits_the_critic(demos, tmp_path):
    from insertkit.lastmile.training.warmstart import WarmStartConfig, warm_start

    ws = WarmStartConfig(actor_steps=300, critic_steps=1000)
    # alpha 0.01 as in real runs: at 1.0 the entropy backup of a cloned, narrow actor swamps the rewards
    sac = dataclasses.replace(TINY, init_temperature=0.01)
    cfg = tiny("gt_pose", warm_start=ws, steps=30, eval_episodes=0, sac=sac)
    trainer = Trainer(cfg, tmp_path / "ws", prior=demos)
    agent = trainer._agent()
    before = _prior_mse(agent, trainer.prior)
    log = warm_start(agent, trainer.prior, ws, cfg.batch_size, "plug_type", seed=3)
    after = _prior_mse(agent, trainer.prior)
    assert after < 0.2 * before
    assert log["critic"][-1]["bc_mse"] < 0.2 * before  # the actor followed the encoder the critic moved
    # The warmed critic has found the seat: Q of the seating transitions (+75) above the others.
    q, term = _prior_q(agent, trainer.prior)
    assert q[term].mean() > q[~term].mean() + 2.0
    for t, o in zip(agent.target_critic.parameters(), agent.critic.parameters(), strict=True):
        assert torch.equal(t, o)  # targets synced to the warmed critic
    # In a run, the warm start happens once, before the initial export: deploy_initial is the cloned actor.
    trainer.run()
    assert json.loads((tmp_path / "ws" / "warm_start.json").read_text())["actor"][-1]["step"] == 300
    initial = LearnedLastMile(tmp_path / "ws" / "deploy_initial")
    feat = Featurizer(cfg.kind, cfg.base, cfg.is_residual)
    assert initial.featurizer.kind.name == feat.kind.name
    with pytest.raises(TrainingError, match="--prior"):
        Trainer(cfg, tmp_path / "no_prior")
    with pytest.raises(TrainingError, match="SAC policy"):
        Trainer(
            tiny("bc_probe", warm_start=ws),
            tmp_path / "bc",
            prior=demos,
            trunk=TinyConvTrunk(8),
            trunk_channels=8,
        )


def test_expert_prior_holds_seated_expert_episodes_as_actor_outputs(tmp_path):
    cfg = tiny("gt_pose", residual=True, expert_prior=1, max_episode_steps=160, eval_episodes=0)
    trainer = Trainer(cfg, tmp_path / "ep")
    prior = trainer.prior
    assert prior.column("terminated").sum() == 1 and bool(prior.column("terminated")[-1])
    assert np.all(np.abs(prior.column("action")) <= 1.0)
    fine = prior.column("obs/gt")[:, 6:]  # the handoff's error, what the residual has to correct
    assert np.abs(fine).max() > 0.05
    assert (tmp_path / "ep" / "prior.npz").is_file()
    with pytest.raises(TrainingError, match="not both"):
        Trainer(cfg, tmp_path / "both", prior=tmp_path)


def test_a_plugin_prior_is_what_an_actor_output_reproduces(tmp_path):
    """The classical `search` records the prior from deploy inputs alone; its actions are executed
    through the actor's composition, so replaying the recorded actor outputs open-loop in the same
    trial gives the same episode, seat included (at the default residual scale its spiral and presses
    are clipped: executed unclipped, the replay would not seat)."""
    base = BaseConfig()
    cfg = tiny(
        expert_prior=1,
        prior_policy="search",
        prior_options=(("follow_gain", 0.0),),
        max_episode_steps=160,
        eval_episodes=0,
        base=base,
    )
    trainer = Trainer(cfg, tmp_path / "search")
    prior = trainer.prior
    actions = prior.column("action")
    assert prior.column("terminated").sum() == 1 and np.all(np.abs(actions) <= 1.0)
    assert np.abs(actions[:, :2]).max() > 0  # it corrected laterally, not only the base descent
    from insertkit.lastmile.training.train import EXPERT_SEED_OFFSET

    replay = iter(actions)
    res = trainer.rollout.episode(
        0, lambda x: next(replay), Featurizer(KINDS["residual_sac"], base), cfg.seed + EXPERT_SEED_OFFSET
    )
    assert res.insertion == "correct" and res.steps == len(actions)
    states = np.stack([t[3]["state"] for t in res.transitions])
    np.testing.assert_allclose(states, prior.column("next_obs/state"), atol=1e-5)


def test_the_cached_prior_is_keyed_by_its_inputs(demos, tmp_path, monkeypatch):
    """prior.npz is reused only for the same inputs: another demonstration folder's contents, another
    seed or other trunk weights rebuild it (a copy of the same folder does not)."""
    import shutil

    import insertkit.lastmile.training.train as train_mod

    built = []
    real = train_mod.prior_from_demos
    monkeypatch.setattr(train_mod, "prior_from_demos", lambda *a, **k: built.append(a[0]) or real(*a, **k))
    cfg, run = tiny("residual_sac", eval_episodes=0), tmp_path / "run"
    first = Trainer(cfg, run, prior=demos).prior
    Trainer(cfg, run, prior=demos)
    copy = tmp_path / "copy"
    shutil.copytree(demos, copy)
    Trainer(cfg, run, prior=copy)
    assert len(built) == 1 and json.loads((run / "prior.json").read_text())["inputs"]["source"] == "demos"
    shard = copy / json.loads((copy / "manifest.json").read_text())["shards"][0]["file"]
    with np.load(shard, allow_pickle=False) as z:
        arrays = {k: z[k] for k in z.files}
    arrays["action"] = arrays["action"] * 0.5  # other demonstrations, same folder layout
    np.savez(shard, **arrays)
    other = Trainer(cfg, run, prior=copy).prior
    assert len(built) == 2 and not np.array_equal(other.column("action"), first.column("action"))
    Trainer(dataclasses.replace(cfg, seed=1), run, prior=copy)
    assert len(built) == 3
    bc, run2 = tiny("bc_probe", eval_episodes=0), tmp_path / "bc"
    trunks = [TinyConvTrunk(8, seed=s) for s in (0, 0, 1)]
    feats = [
        Trainer(bc, run2, prior=demos, trunk=t, trunk_channels=8).prior.column("obs/features") for t in trunks
    ]
    assert len(built) == 5  # the same weights twice: one build; other weights: another
    assert np.array_equal(feats[0], feats[1]) and not np.array_equal(feats[0], feats[2])


def test_cached_prior_rebuilds_stale_inputs_and_refuses_beside_a_run(tmp_path):
    """Same inputs: the cache, no build. Other inputs: rebuilt and reported (`prior_stale` names the
    field). Other inputs beside a run's checkpoints: an error naming the fix, and the cache untouched."""
    from insertkit.lastmile.rl.checkpoint import save_checkpoint
    from insertkit.lastmile.training.prior import PriorError, cached_prior
    from tests.test_rl_resume import make_agent, make_prior

    events, builds = [], []

    def build(seed):
        def _build():
            builds.append(seed)
            return make_prior(np.random.default_rng(seed))

        return _build

    def report(event, data):
        events.append((event, data))

    first = cached_prior(tmp_path, {"seed": 0}, build(0), report)
    again = cached_prior(tmp_path, {"seed": 0}, build(0), report)
    assert builds == [0] and np.array_equal(first.column("action"), again.column("action"))
    assert [e for e, _ in events] == ["prior"] and events[0][1]["transitions"] == len(first)
    other = cached_prior(tmp_path, {"seed": 1}, build(1), report)
    assert builds == [0, 1] and not np.array_equal(other.column("action"), first.column("action"))
    assert events[1] == ("prior_stale", {"changed": ["seed"], "key": events[1][1]["key"]})
    save_checkpoint(tmp_path / "checkpoints", make_agent(False, seed=0), {"online": other})
    key_before = (tmp_path / "prior.json").read_text()
    with pytest.raises(PriorError, match=r"trained on another prior \(seed differ\).*fresh --logdir"):
        cached_prior(tmp_path, {"seed": 2}, build(2), report)
    assert builds == [0, 1] and (tmp_path / "prior.json").read_text() == key_before
