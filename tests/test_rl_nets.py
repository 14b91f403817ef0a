"""Encoders over a frozen trunk; the critic loss (not the actor loss) trains the shared encoder."""

import numpy as np
import pytest
import torch

from insertkit.lastmile.rl.nets import (
    ObservationEncoder,
    StateEncoder,
    StateKey,
    TinyConvTrunk,
    VisualEncoder,
    trunk_output_shape,
)
from insertkit.lastmile.rl.sac import SACAgent, SACConfig, to_torch

pytestmark = pytest.mark.usefixtures("one_torch_thread")


def _visual(latent=16):
    torch.manual_seed(0)
    trunk = TinyConvTrunk(8, seed=1)
    C, h, w = trunk_output_shape(trunk, 16)
    assert (C, h, w) == (8, 4, 4)
    return VisualEncoder(trunk, C, view_channels=8, groups=4, pool=2, latent_dim=latent)


def _obs(rng, B):
    return {
        "images": torch.from_numpy(rng.integers(0, 256, (B, 3, 16, 16, 3), dtype=np.uint8)),
        "ft": torch.randn(B, 6),
        "plug_type": torch.from_numpy(rng.integers(0, 2, B)),
    }


def test_visual_encoder_shapes_and_precomputed_features():
    enc = _visual()
    obs = _obs(np.random.default_rng(0), 5)
    z = enc(obs)
    assert z.shape == (5, 16) and enc.out_dim == 16
    feats = enc.features(obs["images"])
    assert feats.shape == (5, 3, 8, 4, 4)
    assert torch.allclose(enc({"features": feats}), z, atol=1e-6)
    # float16 features (what a buffer stores) give nearly the same latent
    assert torch.allclose(enc({"features": feats.half()}), z, atol=5e-2)
    assert set(enc.preprocess(obs)) == {"features", "ft", "plug_type"}
    assert len(enc.heads) == 3 and enc.heads[0].net[0].weight is not enc.heads[1].net[0].weight
    enc.train()
    assert not enc.trunk.training and all(not p.requires_grad for p in enc.trunk.parameters())
    with pytest.raises(ValueError, match="expected 3 views"):
        enc.features(obs["images"][:, :2])


def test_state_encoder_scales_and_one_hot():
    enc = StateEncoder([StateKey("ft", 6, scale=10.0), StateKey("plug_type", 2, discrete=True)])
    x = enc({"ft": torch.full((2, 6), 20.0), "plug_type": torch.tensor([0, 1])})
    assert torch.equal(x, torch.tensor([[2.0] * 6 + [1, 0], [2.0] * 6 + [0, 1]]))
    mlp_enc = StateEncoder([StateKey("ft", 6)], out_dim=8, hidden=(16,))
    assert mlp_enc({"ft": torch.randn(3, 6)}).shape == (3, 8)


def test_critic_loss_trains_the_encoder_and_the_actor_sees_detached_embeddings():
    rng = np.random.default_rng(0)
    enc = ObservationEncoder(
        {
            "vision": _visual(),
            "state": StateEncoder([StateKey("ft", 6), StateKey("plug_type", 2, discrete=True)], out_dim=8),
        }
    )
    cfg = SACConfig(actor_hidden=(16,), critic_hidden=(16,), num_critics=3, utd_ratio=1)
    agent = SACAgent(enc, 6, cfg, seed=0)
    trunk = enc.parts["vision"].trunk
    opt_params = {id(p) for g in agent.critic_opt.param_groups for p in g["params"]}
    assert not any(id(p) in opt_params for p in trunk.parameters())
    assert agent.target_encoder.parts["vision"].trunk is trunk  # shared, not copied
    B = 8
    o, o2 = _obs(rng, B), _obs(rng, B)
    batch = {
        "obs": o,
        "next_obs": o2,
        "action": torch.rand(B, 6) * 2 - 1,
        "reward": torch.randn(B),
        "terminated": torch.zeros(B, dtype=torch.bool),
    }

    def snap(m):
        return [p.detach().clone() for p in m.parameters()]

    trunk0, enc0 = snap(trunk), snap(enc)
    agent.actor_step(batch)
    # the actor loss leaves the encoder untouched
    assert all(torch.equal(a, b) for a, b in zip(snap(enc), enc0, strict=True))
    agent.critic_step(batch)
    assert all(torch.equal(a, b) for a, b in zip(snap(trunk), trunk0, strict=True))  # frozen trunk
    changed = [not torch.equal(a, b) for a, b in zip(snap(enc), enc0, strict=True)]
    assert any(changed)  # the critic loss moved the trainable heads
    a = agent.act({k: v[0].numpy() for k, v in o.items()})
    assert a.shape == (6,) and np.all(np.abs(a) <= 1)

    # a (G, B) numpy batch through `update` reports the learner-health metrics
    def stack1(v):
        return {kk: stack1(vv) for kk, vv in v.items()} if isinstance(v, dict) else v.numpy()[None]

    m = agent.update(stack1(batch))
    keys = ("critic_loss/0", "critic_loss/2", "q_mean", "target_q_mean", "alpha", "entropy", "actor_loss")
    for key in keys:
        assert np.isfinite(m[key])
    assert to_torch({"x": np.zeros(2)})["x"].dtype == torch.float64
