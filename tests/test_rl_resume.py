"""A run resumed from a checkpoint continues exactly as the uninterrupted run (bit-identical)."""

import json

import numpy as np
import pytest
import torch

from insertkit.lastmile.rl.checkpoint import latest_checkpoint, load_checkpoint, save_checkpoint
from insertkit.lastmile.rl.nets import (
    ObservationEncoder,
    StateEncoder,
    StateKey,
    TinyConvTrunk,
    VisualEncoder,
)
from insertkit.lastmile.rl.replay import FieldSpec, ReplayBuffer
from insertkit.lastmile.rl.sac import CheckpointError, SACAgent, SACConfig, train_step
from insertkit.lastmile.rl.samplers import SamplerConfig, SymmetricSampler

CFG = SACConfig(actor_hidden=(32, 32), critic_hidden=(32, 32), num_critics=4, num_min_critics=2, utd_ratio=3)
SPECS = {
    "s": FieldSpec((4,), "float32"),
    "plug_type": FieldSpec((), "int64"),
    "images": FieldSpec((3, 16, 16, 3), "uint8"),
}


pytestmark = pytest.mark.usefixtures("one_torch_thread")


def make_agent(visual: bool, seed: int) -> SACAgent:
    parts = {"state": StateEncoder([StateKey("s", 4), StateKey("plug_type", 2, discrete=True)], out_dim=16)}
    if visual:
        parts["vision"] = VisualEncoder(TinyConvTrunk(8, seed=0), 8, view_channels=8, groups=4, latent_dim=16)
    torch.manual_seed(seed)  # encoder construction uses the global RNG; the agent's own modules do not
    return SACAgent(ObservationEncoder(parts), 2, CFG, seed=seed)


def toy_obs(rng, s, plug):
    return {
        "s": s.astype(np.float32),
        "plug_type": np.int64(plug),
        "images": rng.integers(0, 256, (3, 16, 16, 3), dtype=np.uint8),
    }


def make_prior(rng) -> ReplayBuffer:
    prior = ReplayBuffer(SPECS, 2, 64)
    for i in range(64):
        s = rng.standard_normal(4)
        o, o2 = toy_obs(rng, s, i % 3 == 0), toy_obs(rng, s * 0.9, i % 3 == 0)
        prior.add(o, rng.uniform(-1, 1, 2), float(-np.abs(s).sum()), o2, i % 9 == 0)
    return prior


def run(agent, sampler, online, env_rng, state, steps):
    """Toy loop: act with the agent (its generator), step a toy system (env_rng), learn."""
    for _ in range(steps):
        obs = toy_obs(env_rng, state["s"], state["plug"])
        a = agent.act(obs)
        s2 = np.clip(state["s"] + 0.3 * np.r_[a, a], -3, 3) + 0.01 * env_rng.standard_normal(4)
        done = bool(env_rng.random() < 0.1)
        online.add(obs, a, float(-np.abs(s2).sum()), toy_obs(env_rng, s2, state["plug"]), done)
        state["s"] = env_rng.standard_normal(4) if done else s2
        state["plug"] = int(env_rng.integers(0, 2)) if done else state["plug"]
        train_step(agent, sampler)


def snapshot(agent):
    out = {
        f"{m}.{k}": v.clone()
        for m in ("encoder", "actor", "critic", "target_critic", "target_encoder")
        for k, v in getattr(agent, m).state_dict().items()
    }
    out["log_alpha"] = agent.log_alpha.detach().clone()
    for name in ("critic_opt", "actor_opt"):
        for pid, st in getattr(agent, name).state_dict()["state"].items():
            for k, v in st.items():
                out[f"{name}.{pid}.{k}"] = v.clone()
    return out


@pytest.mark.parametrize("visual", [False, True])
def test_resume_equals_uninterrupted(tmp_path, visual):
    first, more = 5, 6
    # Uninterrupted.
    rng = np.random.default_rng(0)
    prior = make_prior(rng)
    agent, online = make_agent(visual, seed=1), ReplayBuffer(SPECS, 2, 100)
    sampler = SymmetricSampler(prior, online, SamplerConfig(batch_size=16), seed=2)
    env_rng, state = np.random.default_rng(3), {"s": np.zeros(4), "plug": 0}
    online.add_batch(**{k: v for k, v in prior.gather(np.arange(8)).items() if k != "truncated"})
    run(agent, sampler, online, env_rng, state, first)
    ckpt = save_checkpoint(
        tmp_path / "run",
        agent,
        {"online": online},
        sampler,
        extra={
            "env_rng": json.dumps(env_rng.bit_generator.state),
            "s": state["s"].tolist(),
            "plug": state["plug"],
        },
    )
    run(agent, sampler, online, env_rng, state, more)
    expected = snapshot(agent)

    # Resumed: fresh objects with other seeds, everything restored from the checkpoint.
    agent2 = make_agent(visual, seed=42)
    restored = load_checkpoint(tmp_path / "run", agent2)
    assert restored.path == ckpt and agent2.critic_updates == first * CFG.utd_ratio
    online2 = restored.buffers["online"]
    sampler2 = SymmetricSampler(
        make_prior(np.random.default_rng(0)), online2, SamplerConfig(batch_size=16), seed=77
    )
    sampler2.load_state_dict(restored.sampler_state)
    env_rng2 = np.random.default_rng(0)
    env_rng2.bit_generator.state = json.loads(restored.extra["env_rng"])
    state2 = {"s": np.asarray(restored.extra["s"]), "plug": restored.extra["plug"]}
    run(agent2, sampler2, online2, env_rng2, state2, more)
    got = snapshot(agent2)
    assert got.keys() == expected.keys()
    for k in expected:
        assert torch.equal(got[k], expected[k]), k
    assert agent2.critic_updates == agent.critic_updates and agent2.actor_updates == agent.actor_updates
    assert np.array_equal(online2.column("obs/images"), online.column("obs/images"))
    if visual:  # the frozen trunk is shared by online and target encoders and never trained
        trunk = agent2.encoder.parts["vision"].trunk
        assert agent2.target_encoder.parts["vision"].trunk is trunk
        assert all(not p.requires_grad for p in trunk.parameters())


def test_checkpoint_folder_pointer_pruning_and_config_mismatch(tmp_path):
    agent = make_agent(False, seed=0)
    online = ReplayBuffer(SPECS, 2, 10)
    root = tmp_path / "ckpt"
    assert latest_checkpoint(root) is None
    with pytest.raises(CheckpointError, match="no checkpoint"):
        load_checkpoint(root, agent)
    for step in range(4):
        agent.critic_updates = step
        save_checkpoint(root, agent, {"online": online}, keep=2)
    save_checkpoint(root, agent, {"online": online}, keep=2)  # same step again: replaced, no crash
    assert sorted(p.name for p in root.iterdir()) == ["latest.json", "step-000000002", "step-000000003"]
    assert latest_checkpoint(root).name == "step-000000003"
    other = SACAgent(
        StateEncoder([StateKey("s", 4), StateKey("plug_type", 2, discrete=True)], out_dim=16),
        2,
        SACConfig(actor_hidden=(32, 32), critic_hidden=(32, 32), num_critics=5),
        seed=0,
    )
    with pytest.raises(CheckpointError, match="num_critics"):
        load_checkpoint(root, other)


def _two_checkpoints(tmp_path):
    """Checkpoints at critic updates 1 and 2 of a tiny agent (online rows 1 and 2), and a fresh agent."""
    agent = make_agent(False, seed=0)
    online = ReplayBuffer(SPECS, 2, 10)
    root = tmp_path / "ckpt"
    rng = np.random.default_rng(0)
    for step in (1, 2):
        online.add(toy_obs(rng, np.zeros(4), 0), np.zeros(2), 0.0, toy_obs(rng, np.zeros(4), 0), False, False)
        agent.critic_updates = step
        save_checkpoint(root, agent, {"online": online}, extra={"episode": step}, keep=2)
    return root, make_agent(False, seed=1)


def test_each_checkpoint_file_is_checksummed_in_its_manifest(tmp_path):
    root, _ = _two_checkpoints(tmp_path)
    manifest = json.loads((root / "step-000000002" / "manifest.json").read_text())
    assert set(manifest["files"]) == {"agent.pt", "state.json", "online.npz"}
    import hashlib

    for name, digest in manifest["files"].items():
        assert hashlib.sha256((root / "step-000000002" / name).read_bytes()).hexdigest() == digest


@pytest.mark.parametrize(
    ("damage", "needle"),
    [
        ("truncate:agent.pt", "agent.pt does not match its sha256"),
        ("empty:agent.pt", "agent.pt does not match its sha256"),
        ("truncate:online.npz", "online.npz does not match its sha256"),
        ("truncate:state.json", "state.json does not match its sha256"),
        ("delete:agent.pt", "agent.pt is missing"),
    ],
)
def test_a_damaged_latest_checkpoint_falls_back_to_the_previous_with_one_note(tmp_path, damage, needle):
    root, agent = _two_checkpoints(tmp_path)
    how, name = damage.split(":")
    path = root / "step-000000002" / name
    if how == "delete":
        path.unlink()
    else:
        data = path.read_bytes()
        path.write_bytes(b"" if how == "empty" else data[: len(data) // 2])
    assert latest_checkpoint(root).name == "step-000000001"
    ck = load_checkpoint(root, agent)
    assert ck.path.name == "step-000000001" and ck.extra["episode"] == 1 and len(ck.buffers["online"]) == 1
    assert agent.critic_updates == 1
    assert len(ck.notes) == 1 and needle in ck.notes[0] and "resumed from step-000000001" in ck.notes[0]
    assert "\n" not in ck.notes[0]


@pytest.mark.parametrize(
    "content", [b"", b'{"checkpoint": "step-0000', b"\xff\xfe garbage", b'{"checkpoint": "step-9"}']
)
def test_a_damaged_latest_json_still_finds_the_newest_intact_checkpoint(tmp_path, content):
    root, agent = _two_checkpoints(tmp_path)
    (root / "latest.json").write_bytes(content)
    ck = load_checkpoint(root, agent)
    assert ck.path.name == "step-000000002" and len(ck.notes) == 1 and "latest.json" in ck.notes[0]


def test_no_intact_checkpoint_is_one_error_naming_each_and_the_fix(tmp_path):
    root, agent = _two_checkpoints(tmp_path)
    for step in ("step-000000001", "step-000000002"):
        (root / step / "agent.pt").write_bytes(b"")
    with pytest.raises(
        CheckpointError, match=r"no intact checkpoint .*step-000000002: agent.pt.*fresh --logdir"
    ):
        load_checkpoint(root, agent)
    with pytest.raises(CheckpointError, match="no intact checkpoint"):
        latest_checkpoint(root)


def test_a_checkpoint_without_manifest_loads_if_it_reads_and_is_skipped_if_not(tmp_path):
    root, agent = _two_checkpoints(tmp_path)
    for step in ("step-000000001", "step-000000002"):
        (root / step / "manifest.json").unlink()  # written before checksums existed
    assert load_checkpoint(root, agent).path.name == "step-000000002"
    (root / "step-000000002" / "agent.pt").write_bytes(b"\0" * 10)
    ck = load_checkpoint(root, make_agent(False, seed=2))
    assert ck.path.name == "step-000000001" and "unreadable" in ck.notes[0]
