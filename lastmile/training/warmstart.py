"""Offline warm start of a SAC agent from the prior, before its first online episode.

The research's RLPD never seated because its online episodes never reached the seat: the actor started
random, so the +75 of a seat lived only in the prior and the critic learned, correctly, that the current
actor never gets there. A warm start gives the online phase an actor that already seats some of the time:

1. cloning (`prior_updates` without `critic`): behaviour cloning of the demonstrations into the SAC
   actor (and the encoder, which the critic loss shapes afterwards): MSE of the deterministic action
   plus a weighted negative log-likelihood of the demonstrated action under the tanh-Gaussian, so the
   exploration noise starts at the spread of the demonstrations, not at the actor's initial log-std.
2. the critic warm-up (`prior_updates` with `critic`): critic updates on prior batches (stratified like
   the online ones), with the warm-started actor choosing the next actions of the targets, so the first
   actor updates follow a critic that values this actor rather than random weights; each is followed
   by a BC step of the actor alone, which follows the encoder the critic loss moves. Then the targets
   are synced.

Both run once, deterministically from the run's seed; a resumed run skips them (its checkpoint holds
the result). Online, `SACConfig.actor_bc_weight` keeps the actor near the demonstrations.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import torch
from torch import nn

from insertkit.errors import InsertkitError
from insertkit.lastmile.rl.replay import ReplayBuffer
from insertkit.lastmile.rl.sac import SACAgent, index_batch, to_torch
from insertkit.lastmile.rl.samplers import SamplerConfig, SymmetricSampler

# Demonstrated actions on the +-1 bound would put the log-likelihood at atanh(1): keep them inside.
ACTION_MARGIN = 1e-3


@dataclass(frozen=True)
class WarmStartConfig:
    actor_steps: int = 0  # BC updates of actor + encoder on the prior (0: no actor warm start)
    critic_steps: int = 0  # critic-only updates on prior batches after it (0: none)
    nll_weight: float = 0.1  # weight of the log-likelihood term against the MSE of the mean
    lr: float = 3e-4

    def __post_init__(self) -> None:
        if self.actor_steps < 0 or self.critic_steps < 0:
            raise WarmStartError(
                f"WarmStartConfig.actor_steps and critic_steps must be >= 0, got {self.actor_steps}, "
                f"{self.critic_steps}"
            )
        if self.nll_weight < 0 or not self.lr > 0:
            raise WarmStartError("WarmStartConfig.nll_weight must be >= 0 and lr > 0")

    @property
    def enabled(self) -> bool:
        return self.actor_steps > 0 or self.critic_steps > 0


class WarmStartError(InsertkitError, ValueError):
    """A warm start cannot run as configured (names the field and the fix)."""


def _prior_sampler(prior: ReplayBuffer, batch_size: int, stratify: str | None, seed: int) -> SymmetricSampler:
    cfg = SamplerConfig(batch_size=batch_size, prior_fraction=1.0, stratify_key=stratify, strata=(0, 1))
    return SymmetricSampler(prior, None, cfg, seed)


class _Cloner:
    """BC of the demonstrated actions into the agent's actor (and, if asked, its encoder): MSE of the
    deterministic action + nll_weight x the per-dimension negative log-likelihood under the tanh-Gaussian."""

    def __init__(self, agent: SACAgent, with_encoder: bool, nll_weight: float, lr: float) -> None:
        self.agent, self.with_encoder, self.nll_weight = agent, with_encoder, nll_weight
        modules = (agent.encoder, agent.actor) if with_encoder else (agent.actor,)
        self.params = [p for m in modules for p in m.parameters() if p.requires_grad]
        self.opt = torch.optim.Adam(self.params, lr=lr)
        lim = (1.0 - ACTION_MARGIN) * agent.actor.half_range
        self.lo, self.hi = agent.actor.center - lim, agent.actor.center + lim

    def step(self, batch: dict) -> dict[str, float]:
        agent = self.agent
        target = torch.maximum(torch.minimum(batch["action"].to(torch.float32), self.hi), self.lo)
        with torch.set_grad_enabled(self.with_encoder):
            z = agent.encoder(agent.preprocess(batch["obs"]))
        mse = (agent.actor.deterministic(z) - target).square().mean()
        nll = -agent.actor.log_prob(z, target).mean() / agent.action_dim
        loss = mse + self.nll_weight * nll
        self.opt.zero_grad(set_to_none=True)
        loss.backward()
        nn.utils.clip_grad_norm_(self.params, 10.0)
        self.opt.step()
        return {"bc_mse": float(mse.detach()), "bc_nll": float(nll.detach())}


def prior_updates(
    agent: SACAgent,
    prior: ReplayBuffer,
    steps: int,
    batch_size: int,
    stratify: str | None,
    seed: int,
    nll_weight: float,
    lr: float,
    critic: bool,
) -> list[dict[str, float]]:
    """`steps` updates on prior batches, metrics every 50. Without `critic`: cloning steps of actor and
    encoder. With it: each a critic update followed by a cloning step of the actor alone (the critic loss
    moves the shared encoder, and an actor cloned on the old features would not survive that)."""
    sampler = _prior_sampler(prior, batch_size, stratify, seed)
    cloner = _Cloner(agent, not critic, nll_weight, lr)
    log: list[dict[str, float]] = []
    for step in range(1, steps + 1):
        b = index_batch(to_torch(sampler.sample(1)), 0)
        row: dict[str, float] = {"step": float(step)}
        if critic:
            m = agent.critic_step(b)
            row.update(
                critic_loss=float(m["critic_loss_per"].mean()),
                q_mean=float(m["q_mean"]),
                target_q_mean=float(m["target_q_mean"]),
            )
        row.update(cloner.step(b))
        if step % 50 == 0 or step == steps:
            log.append(row)
    return log


def warm_start(
    agent: SACAgent,
    prior: ReplayBuffer | None,
    config: WarmStartConfig,
    batch_size: int,
    stratify: str | None,
    seed: int,
    after_cloning: Callable[[], list[dict[str, float]]] | None = None,
) -> dict[str, list[dict[str, float]]]:
    """Actor BC, then `after_cloning()` if given (DAgger rounds, `lastmile.training.dagger`: more cloning on the
    clone's own states), then critic warm-up, then the targets set to the online networks (tau = 1)."""
    if not config.enabled and after_cloning is None:
        return {}
    if prior is None or len(prior) == 0:
        raise WarmStartError("a warm start learns from the prior: pass --prior DIR or --expert-prior N")

    def run(steps: int, seed_: int, critic: bool) -> list[dict[str, float]]:
        return prior_updates(
            agent, prior, steps, batch_size, stratify, seed_, config.nll_weight, config.lr, critic=critic
        )

    out = {"actor": run(config.actor_steps, seed, critic=False)}
    if after_cloning is not None:
        out["dagger"] = after_cloning()
    agent.sync_targets()  # the encoder moved: targets start from it, not from its random init
    out["critic"] = run(config.critic_steps, seed + 1, critic=True)
    agent.sync_targets()
    return out


__all__ = ["WarmStartConfig", "WarmStartError", "prior_updates", "warm_start"]
