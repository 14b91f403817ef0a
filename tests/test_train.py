"""Learned last-mile policies: the observation pipeline, the deploy export, training runs that resume
exactly, the privileged expert, and a deployed actor run by the staged pipeline as a plugin. Priors and
the warm start: tests/test_train_prior.py; the ladder's rungs, the shadow teacher and DAgger:
tests/test_train_ladder.py (both use `tiny` from here).

Small networks and short episodes keep this file near a minute on 2 cores; the ladder itself is measured
by `insertkit train` (docs/train.md)."""

import dataclasses
import json

import numpy as np
import pytest
import torch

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
from insertkit.lastmile.training.rollout import Rollout, tier3_of
from insertkit.lastmile.training.train import TrainConfig, Trainer, TrainingError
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
        eval_handoff="privileged",  # the env's handoff (fast); the staged one: test_train_eval_handoff.py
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


def _poison_after_handoff(monkeypatch):
    """After every reset (the handoff placement reads the truth: a training aid), the cell's ground
    truth is shifted by 1 cm: the true port, tip, tip-in-port, grasp and start tip."""
    from insertkit.sim.env import LastMileEnv

    shift = np.eye(4)
    shift[:3, 3] = 0.01
    original_reset = LastMileEnv.reset

    def reset(self, *a, **k):
        out = original_reset(self, *a, **k)
        cell = self._cell
        port, tip, tip_in_port = cell.port, cell.world_T_tip, cell.tip_in_port
        cell.port = lambda *q, **kw: dataclasses.replace(
            port(*q, **kw), world_T_port=port(*q, **kw).world_T_port @ shift
        )
        cell.world_T_tip = lambda: tip() @ shift
        cell.tip_in_port = lambda *q, **kw: tip_in_port(*q, **kw) @ shift
        cell.tcp_T_tip_true = cell.tcp_T_tip_true @ shift
        cell.world_T_tip_start = cell.world_T_tip_start @ shift
        return out

    monkeypatch.setattr(LastMileEnv, "reset", reset)


def test_privileged_state_never_reaches_an_observation(monkeypatch):
    """Every Oracle member of the cell is refused on the observation's path: the env builds each
    observation from `robot_view(cell)`, which raises on any of them, and what the views were read for is
    RobotIO only. And the same episode twice, the second with the cell's truth poisoned after the handoff
    (port, tip, tip in port, grasp, start tip): every actor input and action is bit-identical, only the
    rewards (which read the truth) differ."""
    import insertkit.sim.env as env_module
    from insertkit.robot_io import ORACLE_MEMBERS, ROBOT_IO_MEMBERS, robot_view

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

    views = []
    monkeypatch.setattr(env_module, "robot_view", lambda cell: views.append(robot_view(cell)) or views[-1])
    clean = run()
    assert len(views) == 13  # the reset's observation and one per step, each through a view
    read = set().union(*(v.read for v in views))
    assert read == {"render", "ft_tared", "world_T_tcp", "tcp_twist_world", "plug_type"}
    assert read <= ROBOT_IO_MEMBERS and not read & ORACLE_MEMBERS

    _poison_after_handoff(monkeypatch)
    poisoned = run()
    assert len(clean) == len(poisoned) == 12
    for a, b in zip(clean, poisoned, strict=True):
        assert set(a[0]) == {"state", "plug_type"}
        for key in a[0]:
            np.testing.assert_array_equal(a[0][key], b[0][key])
        np.testing.assert_array_equal(a[1], b[1])
    assert any(a[2] != b[2] for a, b in zip(clean, poisoned, strict=True))


def test_an_observation_that_reads_the_truth_is_refused(monkeypatch):
    """The negative control: an env whose observation read the true tip would raise, not learn from it."""
    from insertkit.robot_io import OracleAccessError
    from insertkit.sim.env import LastMileEnv

    original = LastMileEnv._observation

    def leaky(self, cell):
        obs, fault = original(self, cell)
        obs["tip"] = cell.tip_in_port()
        return obs, fault

    monkeypatch.setattr(LastMileEnv, "_observation", leaky)
    r = Rollout(tiny(max_episode_steps=2).env_config(), (0.0, 0.0))
    with pytest.raises(OracleAccessError, match="tip_in_port is ground truth"):
        r.episode(0, lambda x: np.zeros(6), Featurizer(KINDS["residual_sac"], BaseConfig()), seed=5)
    r.close()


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
        (["--inhand-noise", "0.0003"], "--inhand-noise"),
        (["--inhand-noise", "0.0003,x"], "2 comma-separated numbers"),
        (["--handoff-noise", "-0.001"], "handoff_noise"),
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
