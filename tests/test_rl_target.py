"""The pessimistic TD target (`SACConfig.target_pessimism`): unset, the target is the subset-min it always
was, op for op; set to k, it is the target ensemble's mean minus k times its spread."""

import numpy as np
import pytest
import torch

from insertkit.lastmile.rl.ensemble import sample_subset
from insertkit.lastmile.rl.nets import StateEncoder, StateKey
from insertkit.lastmile.rl.sac import SACAgent, SACConfig, to_torch


def _agent(**changes):
    torch.manual_seed(0)
    enc = StateEncoder([StateKey("s", 3), StateKey("plug_type", 2, discrete=True)], out_dim=8)
    cfg = SACConfig(actor_hidden=(16,), critic_hidden=(16,), num_critics=5, utd_ratio=1, **changes)
    return SACAgent(enc, 2, cfg, seed=3)


def _batch(n=12, utd=None):
    """A fixed batch of tensors; with `utd`, a (utd, n, ...) numpy batch for `update`."""
    rng = np.random.default_rng(7)

    def obs():
        return {
            "s": rng.standard_normal((n, 3)).astype(np.float32),
            "plug_type": rng.integers(0, 2, n).astype(np.int64),
        }

    terminated = np.zeros(n, bool)
    terminated[::4] = True  # some rows end: their target is the reward alone, whatever k
    batch = {
        "obs": obs(),
        "action": rng.uniform(-1, 1, (n, 2)).astype(np.float32),
        "reward": rng.standard_normal(n).astype(np.float32),
        "next_obs": obs(),
        "terminated": terminated,
    }
    if utd is None:
        return to_torch(batch)
    return {
        k: ({kk: vv[None] for kk, vv in v.items()} if isinstance(v, dict) else v[None])
        for k, v in batch.items()
    }


def _perturb_targets(agent):
    """Targets that differ from the online critics (as after training), so the spread is not trivial."""
    with torch.no_grad():
        for p in agent.target_critic.parameters():
            p.add_(0.3 * torch.randn(p.shape, generator=torch.Generator().manual_seed(p.numel())))


def test_the_default_target_is_the_subset_min_it_was_bit_for_bit():
    agent, batch = _agent(), _batch()
    _perturb_targets(agent)
    state = agent.generator.get_state()
    got = agent.td_target(batch, batch["next_obs"])
    # The target as critic_step computed it before the option existed, from the same generator state.
    agent.generator.set_state(state)
    cfg = agent.config
    with torch.no_grad():
        alpha = agent.log_alpha.detach().exp()
        next_a, next_logp = agent.actor.sample(agent.encoder(batch["next_obs"]), agent.generator)
        members = sample_subset(cfg.num_critics, cfg.num_min_critics, agent.generator)
        zt = agent.target_encoder(batch["next_obs"])
        next_q = agent.target_critic(torch.cat([zt, next_a], -1), members=members).min(0).values
        next_q = next_q - alpha * next_logp
        mask = 1.0 - batch["terminated"].to(torch.float32)
        old = batch["reward"] + cfg.gamma * mask * next_q
    assert torch.equal(got, old)


def test_k_lowers_the_target_by_k_times_the_ensemble_spread():
    k = 1.5
    plain, pess = _agent(target_pessimism=0.0), _agent(target_pessimism=k)
    batch = _batch()
    for a in (plain, pess):
        _perturb_targets(a)
    y0 = plain.td_target(batch, batch["next_obs"])
    yk = pess.td_target(batch, batch["next_obs"])
    # The spread of the whole target ensemble at the same next actions (same weights, same draws).
    with torch.no_grad():
        pess.generator.manual_seed(3)  # the agent's seed: the draw td_target made
        next_a, _ = pess.actor.sample(pess.encoder(batch["next_obs"]), pess.generator)
        q = pess.target_critic(torch.cat([pess.target_encoder(batch["next_obs"]), next_a], -1))
    mask = 1.0 - batch["terminated"].to(torch.float32)
    assert torch.allclose(y0 - yk, pess.config.gamma * mask * k * q.std(0), atol=1e-5)
    alive = ~batch["terminated"]
    assert bool((yk[alive] < y0[alive]).all()) and torch.equal(yk[~alive], y0[~alive])


def test_a_pessimistic_update_runs_and_moves_the_critic_toward_the_lower_target():
    batch = _batch(utd=1)
    plain, pess = _agent(target_pessimism=0.0), _agent(target_pessimism=3.0)
    m0, m3 = plain.update(batch), pess.update(batch)
    assert m3["target_q_mean"] < m0["target_q_mean"]
    assert np.isfinite(m3["critic_loss"]) and m3["critic_loss"] != m0["critic_loss"]


@pytest.mark.parametrize("bad", [-0.5, float("nan"), float("inf")])
def test_a_bad_target_pessimism_names_the_field(bad):
    with pytest.raises(ValueError, match="target_pessimism"):
        SACConfig(target_pessimism=bad)
    with pytest.raises(ValueError, match="num_critics >= 2"):
        SACConfig(num_critics=1, num_min_critics=1, target_pessimism=1.0)
