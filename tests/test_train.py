"""Learned last-mile policies: the observation pipeline, the deploy export, training runs that resume
exactly, the privileged expert, and a deployed actor run by the staged pipeline as a plugin.

Small networks and short episodes keep this file near a minute on 2 cores; the ladder itself is measured
by `insertkit train` (docs/train.md)."""

import dataclasses
import json

import numpy as np
import pytest
import torch

from insertkit.geometry_ctrl.teacher import PrivilegedTeacher
from insertkit.lastmile.learned import (
    KINDS,
    STATE_DIM,
    BaseConfig,
    Featurizer,
    LearnedLastMile,
    PolicyArtifactError,
    ResidualSACPolicy,
)
from insertkit.lastmile.rl.nets import TinyConvTrunk
from insertkit.lastmile.rl.sac import SACConfig
from insertkit.lastmile.training.demos import DemoConfig, record_demos
from insertkit.lastmile.training.prior import prior_from_demos
from insertkit.lastmile.training.rewards import label_transitions
from insertkit.lastmile.training.rollout import Rollout, tier3_of
from insertkit.lastmile.training.train import TrainConfig, Trainer, TrainingError
from insertkit.sim.workcell import Workcell
from insertkit.tools.cli import main

TINY = SACConfig(num_critics=3, critic_hidden=(32, 32), actor_hidden=(32, 32), utd_ratio=2)


def tiny(policy="residual_sac", **kw):
    base = dict(
        policy=policy,
        handoff=0.01,
        steps=60,
        max_episode_steps=30,
        warmup_steps=10,
        batch_size=16,
        sac=TINY,
        eval_episodes=2,
        checkpoint_every=1,
        image_size=16,
        state_latent=16,
        visual_latent=16,
    )
    base.update(kw)
    return TrainConfig(**base)


def _agent_params(trainer):
    return [p.detach().clone() for p in trainer.agent.actor.parameters()] + [
        p.detach().clone() for p in trainer.agent.critic.parameters()
    ]


def test_config_errors_name_the_field():
    with pytest.raises(TrainingError, match="policy"):
        TrainConfig(policy="ppo")
    with pytest.raises(TrainingError, match="intervene"):
        TrainConfig(intervene=1.5)
    with pytest.raises(TrainingError, match="prior"):
        Trainer(tiny("bc_probe"), "/tmp/unused-bc", trunk=TinyConvTrunk(8), trunk_channels=8)


def test_privileged_state_never_reaches_an_observation(monkeypatch):
    """The same episode twice, the second with the simulator's true tip pose (what reward and info
    read) poisoned: every actor input and action is bit-identical, only the rewards differ."""
    cfg = tiny(max_episode_steps=12, intervene=0.0)
    torch.manual_seed(0)
    actor = torch.nn.Linear(STATE_DIM, 6)

    def act(x):
        with torch.no_grad():
            return torch.tanh(actor(torch.from_numpy(x["state"]))).numpy()

    def run():
        r = Rollout(cfg.env_config(), cfg.inhand_noise)
        res = r.episode(0, act, Featurizer(KINDS["residual_sac"], cfg.base), seed=5)
        r.close()
        return res.transitions

    clean = run()
    original = Workcell.tip_in_port
    monkeypatch.setattr(
        Workcell,
        "tip_in_port",
        lambda self, *a, **k: original(self, *a, **k) @ np.diag([1, 1, 1, 1.0]) + 0.01,
    )
    poisoned = run()
    assert len(clean) == len(poisoned) == 12
    for a, b in zip(clean, poisoned, strict=True):
        assert set(a[0]) == {"state", "plug_type"}
        for key in a[0]:
            np.testing.assert_array_equal(a[0][key], b[0][key])
        np.testing.assert_array_equal(a[1], b[1])
    assert any(a[2] != b[2] for a, b in zip(clean, poisoned, strict=True))


def test_residual_composition_and_its_inverse():
    from insertkit.lastmile.interface import Handoff

    h = Handoff(0.01, np.eye(4), np.eye(4), np.eye(6), np.eye(4), 0.0156, "sc")
    f = Featurizer(KINDS["residual_sac"], BaseConfig())
    f.reset(h)
    base = f.base_action()
    assert base[2] > 0 and np.allclose(base[[0, 1, 3, 4, 5]], 0)  # along the plug axis (z of tcp_T_tip)
    a = np.array([0.5, -0.2, 0.1, 0.0, 0.3, -0.4])
    np.testing.assert_allclose(f.to_actor_action(f.compose(a)), a, atol=1e-6)
    np.testing.assert_allclose(f.compose(np.zeros(6)), base)
    full = Featurizer(KINDS["rlpd"], BaseConfig())
    full.reset(h)
    np.testing.assert_array_equal(full.compose(a), a)


def test_the_state_reads_the_commanded_target_relative_to_the_handoff():
    """The last six state entries are the integrated command in the handoff target's frame: zero at the
    handoff, then the executed deltas, whatever the measured pose says."""
    from insertkit.lastmile.interface import Handoff
    from insertkit.lastmile.learned import REL_POSE_SCALE

    world_T_tcp = np.eye(4)
    world_T_tcp[:3, 3] = (0.3, -0.2, 0.25)
    h = Handoff(0.01, world_T_tcp, np.eye(4), np.eye(6), np.eye(4), 0.0156, "sc", action_scale=(0.002, 0.02))
    f = Featurizer(KINDS["residual_sac"], BaseConfig())
    f.reset(h)
    obs = {
        "ft": np.zeros(6),
        "tcp_pose": [0.3, -0.2, 0.25, 1, 0, 0, 0],
        "tcp_vel": np.zeros(6),
        "plug_type": 1,
    }
    assert np.all(f.inputs(obs)["state"][-6:] == 0)
    f.advance(np.array([0.5, -0.25, 0.0, 0.0, 0.0, 0.0]))  # 1 mm along x, -0.5 mm along y of the TCP
    np.testing.assert_allclose(
        f.inputs(obs)["state"][-6:] * REL_POSE_SCALE, [0.001, -0.0005, 0, 0, 0, 0], atol=1e-9
    )


def test_the_commanded_target_stays_in_the_box():
    """An actor that always pushes sideways, twists and backs off: the target stops at the box."""
    from insertkit.lastmile.interface import Handoff
    from insertkit.transforms import so3_log

    cfg = BaseConfig()
    h = Handoff(0.04, np.eye(4), np.eye(4), np.eye(6), np.eye(4), 0.0458, "sfp")
    f = Featurizer(KINDS["rlpd"], cfg)
    f.reset(h)
    for _ in range(100):
        f.advance(f.compose(np.array([1.0, 1.0, -1.0, 1.0, 0.0, 1.0])))
    p = f.world_T_cmd[:3, 3]
    assert np.hypot(p[0], p[1]) <= cfg.box_lateral + 1e-9 and p[2] >= -cfg.box_back - 1e-9
    assert np.linalg.norm(so3_log(f.world_T_cmd[:3, :3])) <= cfg.box_rotation + 1e-9
    assert np.hypot(p[0], p[1]) > cfg.box_lateral - 1e-4  # it got there, and no further


def test_expert_seats_from_the_handoff_and_from_off_axis():
    cfg = tiny(max_episode_steps=140, handoff_noise=0.001)
    r = Rollout(cfg.env_config(), cfg.inhand_noise)
    feat = Featurizer(KINDS["rlpd"], cfg.base)
    # SC trials (seed 3 draws two): the expert takes over at once, then after 8 steps of a sideways push
    seats = []
    for after, push in ((0, 0.0), (8, 0.25)):
        res = r.episode(
            1, lambda x, p=push: np.array([p, 0, 0, 0, 0, 0.0]), feat, seed=3, intervene_after=after
        )
        seats.append((res.plug_type, res.insertion, tier3_of(r.env.cell)[1]))
    r.close()
    assert all(s[1] == "correct" and s[2] == "full" for s in seats), seats


class _InterruptError(Exception):
    pass


def _interrupt_after(monkeypatch, episodes):
    """Make the trainer stop (as a Ctrl-C would) right after its checkpoint of episode `episodes`."""
    import insertkit.lastmile.training.train as train_mod

    real = train_mod.save_checkpoint

    def save(directory, agent, buffers, sampler, extra):
        real(directory, agent, buffers, sampler, extra)
        if extra["episode"] >= episodes:
            raise _InterruptError

    monkeypatch.setattr(train_mod, "save_checkpoint", save)


def test_short_run_writes_logs_checkpoints_deploy_and_ladder_and_resumes_exactly(tmp_path, monkeypatch):
    cfg = tiny(intervene=0.5)
    whole = Trainer(cfg, tmp_path / "whole")
    summary = whole.run()
    for name in (
        "episodes.csv",
        "learner.csv",
        "curves.png",
        "ladder.json",
        "deploy/actor.pt",
        "deploy/policy.json",
    ):
        assert (tmp_path / "whole" / name).is_file(), name
    lad = json.loads((tmp_path / "whole" / "ladder.json").read_text())
    assert {"axial_base", "initial", "trained"} <= set(lad) and lad["trained"]["n"] == 2
    # The ladder's handoffs are simulated from the truth: labelled, overall and per rung.
    assert lad["privileged"] == ["port truth", "plug truth"] and "simulated" in lad["handoff"]
    assert all(lad[r]["privileged"] == ["port truth", "plug truth"] for r in ("axial_base", "trained"))
    assert summary["env_steps"] >= 60
    header = (tmp_path / "whole" / "learner.csv").read_text().splitlines()[0].split(",")
    for metric in (
        "critic_loss/0",
        "critic_loss/2",
        "q_mean",
        "target_q_mean",
        "alpha",
        "prior_size",
        "online_size",
    ):
        assert metric in header

    with monkeypatch.context() as m:  # interrupted after its second episode's checkpoint
        _interrupt_after(m, 2)
        with pytest.raises(_InterruptError):
            Trainer(cfg, tmp_path / "split").run()
    resumed = Trainer(cfg, tmp_path / "split")
    resumed.run()
    for a, b in zip(_agent_params(whole), _agent_params(resumed), strict=True):
        assert torch.equal(a, b)
    assert (tmp_path / "whole" / "episodes.csv").read_text() == (
        tmp_path / "split" / "episodes.csv"
    ).read_text()


def test_an_actor_of_another_state_size_is_refused_with_the_fix(tmp_path):
    cfg = tiny(steps=1, eval_episodes=0)
    trainer = Trainer(cfg, tmp_path / "run")
    trainer.run()
    meta_p = tmp_path / "run" / "deploy" / "policy.json"
    meta = json.loads(meta_p.read_text())
    meta["state_dim"] = 19  # an actor exported before the command joined the state
    meta_p.write_text(json.dumps(meta))
    with pytest.raises(PolicyArtifactError, match="retrain"):
        LearnedLastMile(tmp_path / "run" / "deploy")


def test_deployed_actor_matches_the_agent_and_runs_as_a_plugin(tmp_path, capsys):
    trainer = Trainer(tiny(eval_episodes=0, steps=30), tmp_path / "run")
    trainer.run()
    deployed = ResidualSACPolicy(path=tmp_path / "run" / "deploy")
    rng = np.random.default_rng(0)
    for _ in range(5):
        x = {"state": rng.normal(size=STATE_DIM).astype(np.float32), "plug_type": np.int64(rng.integers(2))}
        np.testing.assert_allclose(
            deployed.actor_action(x), trainer.agent.act(x, deterministic=True), atol=1e-6
        )
    with pytest.raises(PolicyArtifactError, match="rlpd"):
        from insertkit.lastmile.learned import RLPDPolicy

        RLPDPolicy(path=tmp_path / "run" / "deploy")
    # the staged pipeline loads it by name, like any plugin
    args = ["episode", "--policy", "residual_sac", "--policy-path", str(tmp_path / "run" / "deploy")]
    main(
        [
            *args,
            "--trials",
            "1",
            "--plug",
            "sc",
            "--seed",
            "3",
            "--handoff",
            "0.01",
            "--json",
            str(tmp_path / "e.json"),
        ]
    )
    rec = json.loads((tmp_path / "e.json").read_text())["records"][0]
    assert rec["policy"] == "residual_sac" and rec["status"] == "ok"
    with pytest.raises(SystemExit) as e:
        main(["episode", "--policy", "rlpd", "--policy-path", str(tmp_path / "nowhere"), "--trials", "1"])
    assert e.value.code == 2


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


@pytest.mark.parametrize(
    "args,needle",
    [
        (["--policy", "ppo"], "not a learned policy"),
        (["--policy", "rlpd", "--prior", "/nonexistent/demos"], "manifest.json"),
        (["--policy", "bc_probe", "--steps", "5"], "--prior"),
        (["--policy", "gt_pose", "--handoff", "0.5"], "handoff"),
        (["--expert-prior", "1", "--prior-policy", "nonesuch"], "prior_policy"),
        (["--expert-prior", "1", "--prior-policy", "search", "--prior-option", "bogus=1"], "bogus"),
        (["--expert-prior", "1", "--prior-option", "follow_gain"], "KEY=VALUE"),
        (["--rungs", "geometric,nonesuch"], "ladder_rungs"),
        (["--residual-scale", "0"], "--residual-scale"),
    ],
)
def test_train_cli_bad_input_is_one_line_and_exit_2(args, needle, tmp_path, capsys):
    with pytest.raises(SystemExit) as e:
        main(["train", *args, "--logdir", str(tmp_path / "run")])
    assert e.value.code == 2
    err = capsys.readouterr().err.strip()
    assert needle in err and len(err.splitlines()) == 1


def test_intervention_anneals_down_and_zero_means_none(tmp_path):
    t = Trainer(tiny(intervene=0.5, intervene_final=0.1, steps=100), tmp_path / "a")
    assert t._intervention_p(0) == 0.5 and abs(t._intervention_p(100) - 0.1) < 1e-12
    t = Trainer(tiny(intervene=0.0, intervene_final=0.1, steps=100), tmp_path / "b")
    assert t._intervention_p(0) == t._intervention_p(50) == t._intervention_p(100) == 0.0


def test_a_run_folder_refuses_other_settings(tmp_path):
    from insertkit.atomic import atomic_write_json

    atomic_write_json(tmp_path / "config.json", tiny().to_json())
    Trainer(dataclasses.replace(tiny(), steps=500), tmp_path)  # more steps: a longer run of the same
    with pytest.raises(TrainingError, match="intervene"):
        Trainer(dataclasses.replace(tiny(), intervene=0.0), tmp_path)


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


def test_a_plugin_rung_runs_on_the_ladder_trials_and_gains_must_be_the_envs(tmp_path):
    from insertkit.geometry_ctrl.impedance import ImpedanceGains
    from insertkit.lastmile.search import SpiralSearch
    from insertkit.lastmile.training.rollout import PluginTakeover

    cfg = tiny(max_episode_steps=160, eval_episodes=1, ladder_rungs=("axial_base", "search"))
    trainer = Trainer(cfg, tmp_path / "rungs")
    lad = trainer.ladder()
    assert list(lad)[-2:] == ["axial_base", "search"] and lad["search"]["n"] == 1
    soft = SpiralSearch(gains=ImpedanceGains.uniform(300.0, 10.0, 50.0, 1.0))
    with pytest.raises(ValueError, match="env's gains"):
        trainer.rollout.episode(
            0,
            lambda x: np.zeros(6),
            Featurizer(KINDS["residual_sac"], cfg.base),
            1,
            intervene_after=0,
            takeover=lambda: PluginTakeover(soft),
        )


def test_a_teacher_in_shadow_labels_the_learners_states(tmp_path):
    """Driven along the teacher's own episode, the shadow teacher labels every step with exactly the
    action it took there (it is told the executed command); driven by the bare base, its labels are
    its corrections, not what was executed."""
    from insertkit.lastmile.search import SpiralSearch
    from insertkit.lastmile.training.rollout import PluginTakeover

    base = BaseConfig(residual_scale=1.0)
    ro = Rollout(dataclasses.replace(tiny().env_config(), max_steps=160), (0.0003, 0.005))
    feat = Featurizer(KINDS["residual_sac"], base)
    search = lambda: PluginTakeover(SpiralSearch())
    own = ro.episode(3, lambda x: np.zeros(6), feat, 5, intervene_after=0, takeover=search)
    replay = iter([t[1] for t in own.transitions])
    shadowed = ro.episode(3, lambda x: next(replay), feat, 5, shadow=search)
    np.testing.assert_allclose(
        np.stack([t[1] for t in shadowed.transitions]), np.stack([t[1] for t in own.transitions]), atol=1e-6
    )
    bare = ro.episode(3, lambda x: np.zeros(6), feat, 5, shadow=search)
    labels = np.stack([t[1] for t in bare.transitions])
    assert np.abs(labels).max() > 0.05  # executed: all zeros

    class Unsynced(PluginTakeover):
        def sync(self, world_T_cmd):  # believes its own commands were executed
            pass

    unsynced = ro.episode(3, lambda x: np.zeros(6), feat, 5, shadow=lambda: Unsynced(SpiralSearch()))
    assert np.abs(np.stack([t[1] for t in unsynced.transitions]) - labels).max() > 0.05
    ro.close()


def test_dagger_rounds_label_the_clone_and_leave_the_prior_alone(tmp_path):
    from insertkit.lastmile.training.dagger import DaggerConfig, DaggerError, aggregate

    cfg = tiny(
        expert_prior=1,
        prior_policy="search",
        base=BaseConfig(residual_scale=1.0),
        max_episode_steps=160,
        eval_episodes=0,
        steps=1,
        warm_start=dataclasses.replace(tiny().warm_start, actor_steps=20),
        dagger=DaggerConfig(rounds=2, episodes=1, updates=5),
    )
    trainer = Trainer(cfg, tmp_path / "dagger")
    n_prior = len(trainer.prior)
    trainer.run()
    log = json.loads((tmp_path / "dagger" / "warm_start.json").read_text())["dagger"]
    assert [row["round"] for row in log] == [0, 1]
    assert 0 < log[0]["labels"] < log[1]["labels"] <= 2 * 160  # one clone episode a round, aggregated
    assert len(trainer.prior) == n_prior  # labels are not executed actions: never in the critic's prior
    assert (tmp_path / "dagger" / "dagger.png").stat().st_size > 0
    both = aggregate(
        trainer.prior,
        [
            (
                trainer.prior.gather(np.array(0))["obs"],
                np.ones(6),
                0.0,
                trainer.prior.gather(np.array(0))["obs"],
                False,
                False,
            )
        ],
    )
    assert len(both) == n_prior + 1 and np.all(both.column("action")[-1] == 1.0)
    with pytest.raises(DaggerError, match="episodes"):
        DaggerConfig(rounds=1, episodes=0)
    with pytest.raises(TrainingError, match="dagger-rounds"):
        Trainer(dataclasses.replace(tiny(), dagger=DaggerConfig(rounds=1)), tmp_path / "noprior")


def test_a_resume_with_other_steps_keeps_the_ring_and_the_anneal_and_says_so(tmp_path):
    """--steps sized the online ring and drives the intervention anneal: a run resumed with other steps
    keeps both as the run started them (and says so) instead of re-annealing from a new horizon."""
    from insertkit.lastmile.rl.checkpoint import latest_checkpoint
    from insertkit.lastmile.rl.replay import ReplayBuffer

    cfg = tiny(intervene=0.5, intervene_final=0.1, steps=30, eval_episodes=0)
    Trainer(cfg, tmp_path / "run").run()
    events = []
    longer = Trainer(
        dataclasses.replace(cfg, steps=60), tmp_path / "run", progress=lambda e, d: events.append((e, d))
    )
    summary = longer.run()
    (resume,) = [d for e, d in events if e == "resume"]
    assert resume["anneal_steps"] == 30 and "--steps 60" in resume["note"] and "30-step" in resume["note"]
    assert longer.anneal_steps == 30 and longer._intervention_p(30) == pytest.approx(0.1)
    assert summary["env_steps"] >= 60 and summary["anneal_steps"] == 30
    ckpt = latest_checkpoint(tmp_path / "run" / "checkpoints")
    assert json.loads((ckpt / "state.json").read_text())["extra"]["anneal_steps"] == 30
    assert ReplayBuffer.load(ckpt / "online.npz").capacity == 30 + cfg.max_episode_steps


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


def test_the_ladder_names_the_axial_base_and_runs_the_geometric_plugin(tmp_path, monkeypatch):
    """The rung that runs the residual's base descent alone is `axial_base`; `geometric` is the plugin."""
    import insertkit.lastmile.training.train as train_mod

    made = []
    real = train_mod.plugin_takeover
    monkeypatch.setattr(
        train_mod, "plugin_takeover", lambda name, options=(): made.append(name) or real(name, options)
    )
    assert TrainConfig().ladder_rungs == ("axial_base", "initial", "trained")
    lad = Trainer(
        tiny(eval_episodes=1, ladder_rungs=("axial_base", "geometric")), tmp_path / "rungs"
    ).ladder()
    assert {"axial_base", "geometric"} <= set(lad) and lad["geometric"]["n"] == 1
    # The plugin is checked at construction and run on its rung; the base is no plugin.
    assert made.count("geometric") == 2 and "axial_base" not in made


def test_gt_pose_in_the_staged_pipeline_reads_the_true_port_labelled_privileged(
    tmp_path, monkeypatch, sample_trials
):
    """In the staged pipeline gt_pose is handed the true port (its correction input is the estimate's
    error, not the estimate compared with itself: zero), and the run says `privileged: port truth`."""
    from insertkit.episodes.staged import run_staged_batch, staged_factory
    from insertkit.lastmile.learned import GT_FINE_SCALE, GTPosePolicy, PortTruthMissingError

    Trainer(tiny("gt_pose", steps=1, eval_episodes=0), tmp_path / "run").run()
    deploy = tmp_path / "run" / "deploy"
    with pytest.raises(PortTruthMissingError, match="privileged"):
        GTPosePolicy(path=deploy).act({})
    seen = []
    real = GTPosePolicy.actor_action
    monkeypatch.setattr(
        GTPosePolicy, "actor_action", lambda self, x: seen.append(x["gt"].copy()) or real(self, x)
    )
    factory = staged_factory(
        "gt_pose",
        estimator="noisy",
        plug_pose="nominal",
        handoff=0.01,
        time_cap=0.2,
        lastmile_options={"path": str(deploy)},
    )
    (res,) = run_staged_batch([sample_trials.trials[2]], factory, seed=4)
    assert res.record.privileged == ["port truth"] and res.diagnostics["pipeline"]["privileged"] == [
        "port truth"
    ]
    fine = np.stack(seen)[:, 6:] * np.asarray(GT_FINE_SCALE)  # the true port in the estimate's frame
    assert len(seen) >= 2 and np.abs(fine).max() > 0
    np.testing.assert_allclose(
        np.linalg.norm(fine[:, :3], axis=1) * 1e3, res.diagnostics["port_estimate"]["pos_err_mm"], rtol=1e-3
    )
