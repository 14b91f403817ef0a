"""Reward relabelling equals the env's reward; the BC probe's relative frame and loss."""

import numpy as np
import pytest
import torch

from insertkit.lastmile.rl.bc import (
    BCConfig,
    GaussianBCPolicy,
    bc_loss,
    bc_update,
    body_twist,
    gaussian_nll,
    pose7_to_T,
    relative_features,
    relative_pose,
)
from insertkit.lastmile.rl.nets import StateEncoder, StateKey
from insertkit.lastmile.training.rewards import (
    label_episode,
    label_transitions,
    shaped_rewards,
    terminal_bonus,
)
from insertkit.sim.env import LastMileConfig, LastMileEnv
from insertkit.transforms import make_T, rot_to_quat_wxyz, rpy_to_rot, so3_exp

pytestmark = pytest.mark.usefixtures("one_torch_thread")


def test_relabelled_rewards_equal_the_env_rewards():
    cfg = LastMileConfig(image_size=16, max_steps=6, plug_type="sc")
    env = LastMileEnv(cfg)
    _, info = env.reset(seed=3)
    tips, rewards, entrance = [info["tip_in_port"]], [], info["depth_m"] - info["tip_in_port"][2, 3]
    rng = np.random.default_rng(0)
    done = False
    while not done:
        _, r, term, trunc, info = env.step(rng.uniform(-1, 1, 6) * np.r_[1, 1, 1, 0.2, 0.2, 0.2])
        tips.append(info["tip_in_port"])
        rewards.append(r)
        done = term or trunc
    env.close()
    labelled, terminated = label_episode(tips, entrance, info["insertion"], cfg)
    assert np.allclose(labelled, rewards, atol=1e-5)
    assert not terminated[:-1].any() and terminated[-1] == (info["insertion"] != "none")
    n = len(rewards)
    per_row = label_transitions(
        tips[:-1], tips[1:], np.ones(n, np.int64), [info["insertion"]] * n, terminated, cfg
    )
    assert np.allclose(per_row, rewards, atol=1e-5)


def test_terminal_terms():
    assert np.allclose(shaped_rewards([0.0, 1.0, 3.0], 0.5), [0.5, 1.5])
    cfg = LastMileConfig()
    assert terminal_bonus("correct", cfg) == 75.0 and terminal_bonus("wrong", cfg) == -12.0
    eye = [np.eye(4)] * 3
    r, d = label_episode(eye, 0.01, "correct", cfg)
    assert d.tolist() == [False, True] and r[-1] == pytest.approx(75.0 - cfg.step_cost)
    r, d = label_episode(eye, 0.01, "correct", cfg, terminal_score=60.5)  # Tier 3 score instead
    assert r[-1] == pytest.approx(60.5 - cfg.step_cost)
    with pytest.raises(ValueError, match="insertion must be one of"):
        label_episode(eye, 0.01, "seated", cfg)
    r = label_transitions(eye[:2], eye[1:], [0, 1], ["none", "wrong"], [False, True], cfg)
    assert np.allclose(r, [-cfg.step_cost, -cfg.step_cost - 12.0])


def _pose7(T):
    return np.r_[T[:3, 3], rot_to_quat_wxyz(T[:3, :3])]


def test_relative_pose_and_body_twist():
    start = make_T(rpy_to_rot(0.1, 0.2, 0.3), [0.5, 0.0, 0.2])
    assert np.allclose(relative_pose(_pose7(start), _pose7(start)), 0, atol=1e-7)
    moved = start @ make_T(so3_exp([0, 0, 0.1]), [0.0, 0.0, 0.01])  # 1 cm along the tool axis
    assert np.allclose(relative_pose(_pose7(start), _pose7(moved)), [0, 0, 0.01, 0, 0, 0.1], atol=1e-7)
    R = pose7_to_T(_pose7(start))[:3, :3]
    v_body = np.array([0.01, -0.02, 0.03, 0.1, 0.0, -0.2])
    v_world = np.r_[R @ v_body[:3], R @ v_body[3:]]
    assert np.allclose(body_twist(_pose7(start), v_world), v_body, atol=1e-7)
    assert relative_features(_pose7(start), _pose7(moved), v_world).shape == (12,)


def test_bc_loss_and_a_quick_fit():
    mean, log_std, target = torch.randn(7, 6), 0.2 * torch.randn(7, 6), torch.randn(7, 6)
    ref = -torch.distributions.Normal(mean, log_std.exp()).log_prob(target).sum(-1)
    assert torch.allclose(gaussian_nll(mean, log_std, target), ref, atol=1e-5)
    loss, m = bc_loss(mean, log_std, target, BCConfig(nll_weight=0.0))
    assert torch.isclose(loss, (mean - target).square().mean()) and set(m) >= {"nll", "mse"}

    torch.manual_seed(0)
    W = torch.randn(12, 6) * 0.3
    x = torch.randn(512, 12)
    y = torch.tanh(x @ W)
    policy = GaussianBCPolicy(StateEncoder([StateKey("rel", 12)]), 6, BCConfig(hidden=(64, 64), lr=3e-3))
    opt = torch.optim.Adam(policy.parameters(), lr=policy.config.lr)
    first = bc_update(policy, opt, {"obs": {"rel": x}, "action": y})
    for _ in range(300):
        last = bc_update(policy, opt, {"obs": {"rel": x}, "action": y})
    assert last["mse"] < first["mse"] / 10
    assert policy.act({"rel": x[0].numpy()}).shape == (6,)


def test_actor_bc_weight_pulls_the_actor_toward_the_prior_actions():
    """With the TD3+BC-style term, actor updates on batches whose prior rows all take action c bring the
    deterministic action toward c; without it (RLPD), they do not."""
    import torch

    from insertkit.lastmile.rl.nets import StateEncoder, StateKey
    from insertkit.lastmile.rl.sac import SACAgent, SACConfig

    rng = np.random.default_rng(0)
    c = np.array([0.6, -0.4], np.float32)
    B = 64
    obs = {"s": rng.standard_normal((B, 3)).astype(np.float32)}
    batch = {
        "obs": {k: torch.from_numpy(v) for k, v in obs.items()},
        "action": torch.from_numpy(np.tile(c, (B, 1))),
        "source": torch.from_numpy(np.r_[np.zeros(B // 2), np.ones(B // 2)].astype(np.int8)),
    }
    errors = {}
    for w in (0.0, 50.0):
        cfg = SACConfig(actor_hidden=(32,), critic_hidden=(32,), num_critics=2, actor_bc_weight=w)
        torch.manual_seed(0)
        agent = SACAgent(StateEncoder([StateKey("s", 3)]), 2, cfg, seed=0)
        for _ in range(300):
            m = agent.actor_step(batch)
        det = agent.act_batch(batch["obs"], deterministic=True)
        errors[w] = float(np.abs(det - c).mean())
        assert ("actor_bc_mse" in m) and (w == 0.0 or float(m["actor_bc_mse"]) > 0)
    assert errors[50.0] < 0.3 * errors[0.0], errors


def test_anchor_weight_holds_the_actor_near_its_anchor_on_every_row():
    """Actor updates against a (random) critic move the actor; with the anchor term the deterministic
    action stays near the frozen anchor's, on online rows too (no prior rows here). The anchor survives a
    state_dict round trip."""
    import torch

    from insertkit.lastmile.rl.nets import StateEncoder, StateKey
    from insertkit.lastmile.rl.sac import SACAgent, SACConfig

    rng = np.random.default_rng(1)
    B = 64
    obs = {"s": torch.from_numpy(rng.standard_normal((B, 3)).astype(np.float32))}
    batch = {"obs": obs, "source": torch.ones(B, dtype=torch.int8)}
    drift = {}
    for w in (0.0, 50.0):
        cfg = SACConfig(actor_hidden=(32,), critic_hidden=(32,), num_critics=2, anchor_weight=w)
        torch.manual_seed(0)
        agent = SACAgent(StateEncoder([StateKey("s", 3)]), 2, cfg, seed=0)
        agent.set_anchor()
        start = agent.act_batch(obs, deterministic=True)
        for _ in range(200):
            m = agent.actor_step(batch)
        drift[w] = float(np.abs(agent.act_batch(obs, deterministic=True) - start).mean())
        assert "actor_anchor_mse" in m
    assert drift[50.0] < 0.5 * drift[0.0], drift
    clone = SACAgent(StateEncoder([StateKey("s", 3)]), 2, cfg, seed=5)
    clone.load_state_dict(agent.state_dict())
    assert torch.equal(clone.anchor_policy(obs)[0], agent.anchor_policy(obs)[0])
    held = agent.anchor_policy(obs)[0]
    with torch.no_grad():  # the critic loss moves the shared encoder; the anchor keeps its own copy
        for p in agent.encoder.parameters():
            p.add_(0.1)
    assert torch.equal(agent.anchor_policy(obs)[0], held)


def test_anchor_log_std_holds_the_exploration_width_too():
    """The temperature pushes the entropy to its target; with the log-std in the anchor, the actor's
    log-std stays near the anchor's instead of drifting to it."""
    import torch

    from insertkit.lastmile.rl.nets import StateEncoder, StateKey
    from insertkit.lastmile.rl.sac import SACAgent, SACConfig

    rng = np.random.default_rng(2)
    B = 64
    obs = {"s": torch.from_numpy(rng.standard_normal((B, 3)).astype(np.float32))}
    batch = {"obs": obs, "source": torch.ones(B, dtype=torch.int8)}
    drift = {}
    for w in (0.0, 50.0):
        cfg = SACConfig(
            actor_hidden=(32,),
            critic_hidden=(32,),
            num_critics=2,
            anchor_weight=20.0,
            anchor_log_std_weight=w,
            init_temperature=1.0,
            target_entropy=4.0,  # far above the initial entropy: the temperature widens the actor
        )
        torch.manual_seed(0)
        agent = SACAgent(StateEncoder([StateKey("s", 3)]), 2, cfg, seed=0)
        agent.set_anchor()
        held = agent.anchor_policy(agent.preprocess(obs))[1]
        for _ in range(200):
            agent.actor_step(batch)
        with torch.no_grad():
            log_std = agent.actor(agent.encoder(agent.preprocess(obs)))[1]
        drift[w] = float((log_std - held).abs().mean())
    assert drift[50.0] < 0.5 * drift[0.0], drift
    with pytest.raises(ValueError, match="anchor_log_std_weight"):
        SACConfig(anchor_log_std_weight=-1.0)


def test_an_own_actor_encoder_keeps_the_critics_updates_off_the_actors_mean():
    """The critic loss trains the shared encoder; an actor reading it moves with it (the negative
    control), one reading its own frozen copy does not, through critic updates and a state_dict round trip."""
    from insertkit.lastmile.rl.sac import SACAgent, SACConfig

    rng = np.random.default_rng(2)
    B = 64
    obs = {"s": torch.from_numpy(rng.standard_normal((B, 3)).astype(np.float32))}
    nxt = {"s": torch.from_numpy(rng.standard_normal((B, 3)).astype(np.float32))}
    batch = {
        "obs": obs,
        "next_obs": nxt,
        "action": torch.from_numpy(rng.uniform(-1, 1, (B, 2)).astype(np.float32)),
        "reward": torch.from_numpy(rng.standard_normal(B).astype(np.float32)),
        "terminated": torch.zeros(B, dtype=torch.bool),
    }
    drift = {}
    for own in (False, True):
        cfg = SACConfig(actor_hidden=(32,), critic_hidden=(32,), num_critics=2, actor_own_encoder=own)
        agent = SACAgent(StateEncoder([StateKey("s", 3)], out_dim=8, hidden=(16,)), 2, cfg, seed=0)
        if own:
            agent.freeze_actor_encoder()
        start = agent.act_batch(obs, deterministic=True)
        encoder_before = [p.detach().clone() for p in agent.encoder.parameters()]
        for _ in range(30):
            agent.critic_step(batch)
        moved = max(
            float((p.detach() - q).abs().max())
            for p, q in zip(agent.encoder.parameters(), encoder_before, strict=True)
        )
        assert moved > 1e-3  # the critics trained the shared encoder either way
        drift[own] = float(np.abs(agent.act_batch(obs, deterministic=True) - start).max())
        if own:
            clone = SACAgent(StateEncoder([StateKey("s", 3)], out_dim=8, hidden=(16,)), 2, cfg, seed=5)
            clone.load_state_dict(agent.state_dict())
            assert np.array_equal(
                clone.act_batch(obs, deterministic=True), agent.act_batch(obs, deterministic=True)
            )
    assert drift[True] == 0.0 and drift[False] > 1e-4, drift


def test_a_moved_anchor_is_the_actor_it_was_set_from_on_its_own_encoder():
    """`set_anchor` later in a run (the trainer's `anchor_to_best` ratchet) holds the actor as it acts
    then: on its own frozen encoder, not the shared one the critics moved since, and through a round trip."""
    from insertkit.lastmile.rl.sac import SACAgent, SACConfig

    rng = np.random.default_rng(3)
    B = 64
    obs = {"s": torch.from_numpy(rng.standard_normal((B, 3)).astype(np.float32))}
    batch = {
        "obs": obs,
        "next_obs": {"s": torch.from_numpy(rng.standard_normal((B, 3)).astype(np.float32))},
        "action": torch.from_numpy(rng.uniform(-1, 1, (B, 2)).astype(np.float32)),
        "reward": torch.from_numpy(rng.standard_normal(B).astype(np.float32)),
        "terminated": torch.zeros(B, dtype=torch.bool),
        "source": torch.ones(B, dtype=torch.int8),
    }
    cfg = SACConfig(
        actor_hidden=(32,), critic_hidden=(32,), num_critics=2, actor_own_encoder=True, anchor_weight=1.0
    )
    agent = SACAgent(StateEncoder([StateKey("s", 3)], out_dim=8, hidden=(16,)), 2, cfg, seed=0)
    agent.set_anchor()
    agent.freeze_actor_encoder()
    first = agent.anchor_policy(obs)[0].clone()
    for _ in range(30):  # the critics move the shared encoder, the actor its head
        agent.critic_step(batch)
        agent.actor_step(batch)
    now = torch.from_numpy(agent.act_batch(obs, deterministic=True))
    assert float((now - first).abs().max()) > 1e-4  # the actor moved away from its first anchor
    agent.set_anchor()
    assert torch.allclose(agent.anchor_policy(obs)[0], now, atol=1e-6)
    clone = SACAgent(StateEncoder([StateKey("s", 3)], out_dim=8, hidden=(16,)), 2, cfg, seed=5)
    clone.load_state_dict(agent.state_dict())
    assert torch.equal(clone.anchor_policy(obs)[0], agent.anchor_policy(obs)[0])
    assert np.array_equal(clone.act_batch(obs, deterministic=True), agent.act_batch(obs, deterministic=True))
