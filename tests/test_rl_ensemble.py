"""The batched critic ensemble equals independent critics; subset-min targets; the Bellman target."""

import numpy as np
import pytest
import torch

from insertkit.lastmile.rl.ensemble import CriticEnsemble, ema_update, sample_subset, subset_min
from insertkit.lastmile.rl.nets import StateEncoder, StateKey
from insertkit.lastmile.rl.sac import SACAgent, SACConfig, to_torch

pytestmark = pytest.mark.usefixtures("one_torch_thread")


def _ensemble(n=10, layer_norm=True):
    torch.manual_seed(0)
    ens = CriticEnsemble(9, (32, 24), n=n, layer_norm=layer_norm)
    with torch.no_grad():  # non-trivial LayerNorm affine parameters
        for p in [*ens.ln_scales, *ens.ln_biases, *ens.biases]:
            p.add_(0.1 * torch.randn_like(p))
    return ens


@pytest.mark.parametrize("layer_norm", [True, False])
def test_batched_ensemble_equals_a_loop_over_independent_critics(layer_norm):
    ens = _ensemble(layer_norm=layer_norm)
    critics = [ens.member(i) for i in range(ens.n)]
    x = torch.randn(17, 9)
    q = ens(x)
    loop = torch.stack([c(x).squeeze(-1) for c in critics])
    assert q.shape == (10, 17)
    assert torch.allclose(q, loop, atol=1e-5)
    # Per-member inputs (n, B, D).
    xs = torch.randn(10, 17, 9)
    assert torch.allclose(
        ens(xs), torch.stack([c(xs[i]).squeeze(-1) for i, c in enumerate(critics)]), atol=1e-5
    )
    # Gradients: sum of per-critic losses, member i's weights get critic i's gradient.
    y = torch.randn(17)
    (ens(x) - y).square().mean(1).sum().backward()
    for i, c in enumerate(critics):
        (c(x).squeeze(-1) - y).square().mean().backward()
        first, last = c[0], c[-1]
        assert torch.allclose(ens.weights[0].grad[i], first.weight.grad.T, atol=1e-5)
        assert torch.allclose(ens.biases[-1].grad[i, 0], last.bias.grad, atol=1e-5)
        if layer_norm:
            assert torch.allclose(ens.ln_scales[0].grad[i, 0], c[1].weight.grad, atol=1e-5)


def test_member_subset_forward_and_detached_forward():
    ens = _ensemble()
    x = torch.randn(8, 9)
    idx = torch.tensor([2, 7])
    assert torch.allclose(ens(x, members=idx), ens(x)[idx], atol=1e-6)
    xa = x.clone().requires_grad_(True)
    ens(xa, detach=True).sum().backward()
    assert xa.grad is not None and all(p.grad is None for p in ens.parameters())


def test_subset_min_is_min_over_the_chosen_subset():
    q = torch.randn(10, 32)
    g = torch.Generator().manual_seed(5)
    idx = sample_subset(10, 2, g)
    assert idx.shape == (2,) and len(set(idx.tolist())) == 2
    assert torch.equal(idx, sample_subset(10, 2, torch.Generator().manual_seed(5)))
    expected = torch.minimum(q[idx[0]], q[idx[1]])
    assert torch.equal(subset_min(q, idx), expected)
    one = sample_subset(10, 1, g)
    assert torch.equal(subset_min(q, one), q[one[0]])  # subset 1: one random critic, no min
    assert torch.equal(subset_min(q, torch.arange(10)), q.min(0).values)
    seen = {tuple(sample_subset(10, 2, g).tolist()) for _ in range(300)}
    assert len(seen) > 30  # subsets vary
    with pytest.raises(ValueError, match="subset size"):
        sample_subset(10, 11, g)


def test_ema_update():
    t, o = [torch.zeros(3), torch.ones(2)], [torch.ones(3), torch.zeros(2)]
    ema_update(t, o, 0.25)
    assert torch.allclose(t[0], torch.full((3,), 0.25)) and torch.allclose(t[1], torch.full((2,), 0.75))


def test_critic_step_uses_the_subset_min_bellman_target():
    """Replays the agent's generator to rebuild y = r + gamma (1 - d) (min_M Q' - alpha log pi')."""
    cfg = SACConfig(actor_hidden=(16,), critic_hidden=(16,), num_critics=6, num_min_critics=2, gamma=0.9)
    agent = SACAgent(StateEncoder([StateKey("s", 4)]), 2, cfg, seed=3)
    rng = np.random.default_rng(0)
    B = 12
    batch = to_torch(
        {
            "obs": {"s": rng.standard_normal((B, 4)).astype(np.float32)},
            "next_obs": {"s": rng.standard_normal((B, 4)).astype(np.float32)},
            "action": rng.uniform(-1, 1, (B, 2)).astype(np.float32),
            "reward": rng.standard_normal(B).astype(np.float32),
            "terminated": rng.random(B) < 0.5,
        }
    )
    g = torch.Generator()
    g.set_state(agent.generator.get_state())
    with torch.no_grad():
        z = batch["next_obs"]["s"]
        next_a, next_logp = agent.actor.sample(z, g)
        members = sample_subset(6, 2, g)
        q_all = agent.target_critic(torch.cat([z, next_a], -1))
        soft = subset_min(q_all, members) - agent.alpha * next_logp
        y = batch["reward"] + 0.9 * (1 - batch["terminated"].float()) * soft
    metrics = agent.critic_step(batch)
    assert metrics["target_q_mean"].item() == pytest.approx(y.mean().item(), abs=1e-5)
    assert metrics["critic_loss_per"].shape == (6,)
