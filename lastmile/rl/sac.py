"""Soft actor-critic with a critic ensemble and random subset-min targets: the RLPD learner, in torch.

One `SACAgent.update(batch)` is one env step's worth of learning: `utd_ratio` critic updates, one per
(B, ...) slice of a (G, B, ...) batch, each followed by an EMA step of the targets, then one actor update
and one temperature update on the last slice (RLPD's `update`). It returns a flat dict of floats
(learner-health metrics) for CSV or TensorBoard.

Per critic update, with a random subset M of the target critics drawn from the agent's generator:
    y = r + gamma (1 - terminated) (min_{i in M} Q'_i(s', a') - [backup_entropy] alpha log pi(a'|s')),
    a' ~ pi(. | enc(s')),  L_i = mean_B (Q_i(enc(s), a) - y)^2,  L = mean_i L_i.
With `target_pessimism` k set, min_{i in M} Q'_i is replaced by the whole target ensemble's
mean_i Q'_i - k std_i Q'_i (no subset is drawn): a lower bound whose pessimism is a number, not the
subset size's side effect (`td_target`).
Actor: mean_B (alpha log pi(a|z) - mean_i Q_i(z, a)) with z = enc(s) detached (the critic loss alone shapes
the encoder). Temperature: mean_B alpha (-log pi - target_entropy), on log alpha.

All randomness of the agent (action noise, critic subsets) comes from its own `torch.Generator`, seeded
explicitly and checkpointed with everything else (`state_dict`), so a resumed run repeats an
uninterrupted one bit for bit. `checkpoint.py` bundles agent, buffers and sampler on disk.

One idea in one file (a little over 400 lines): the agent, whose targets, losses and update loop share its
networks, optimizers and generator; split apart they would pass all of them around.
"""

from __future__ import annotations

import copy
import dataclasses
import json
import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, cast

import numpy as np
import torch
from torch import Tensor, nn

from insertkit.errors import InsertkitError
from insertkit.lastmile.rl.ensemble import CriticEnsemble, ema_update, mean_minus_spread, sample_subset
from insertkit.lastmile.rl.nets import TanhGaussianActor, seeded
from insertkit.lastmile.rl.samplers import SymmetricSampler

FORMAT = "insertkit.sac/1"


class CheckpointError(InsertkitError, ValueError):
    """A checkpoint is missing, incomplete or was written by an agent with another configuration."""


@dataclass(frozen=True)
class SACConfig:
    actor_hidden: tuple[int, ...] = (256, 256)
    critic_hidden: tuple[int, ...] = (256, 256)
    num_critics: int = 10
    num_min_critics: int = 2  # subset size of the target min; 1 = one random critic, no min
    critic_layer_norm: bool = True
    gamma: float = 0.97
    tau: float = 0.005
    utd_ratio: int = 8  # critic updates per env step (per `update`), one actor update
    actor_lr: float = 3e-4
    critic_lr: float = 3e-4
    temperature_lr: float = 3e-4
    init_temperature: float = 1.0
    # None: -|A| / 2 (RLPD, HIL-SERL). Entropy is measured in the scaled action space, so action bounds
    # with half-ranges h_i shift it by sum(log h_i) against [-1, 1].
    target_entropy: float | None = None
    backup_entropy: bool = True
    log_std_min: float = -20.0
    log_std_max: float = 2.0
    action_low: tuple[float, ...] | None = None  # None: -1 per dimension
    action_high: tuple[float, ...] | None = None  # None: +1 per dimension
    grad_clip_norm: float | None = None
    # TD3+BC-style pull of the actor toward the prior's actions: actor loss += w * mean|Q| * MSE(actor's
    # deterministic action, prior action) over the batch's prior rows (`batch["source"] == 0`). 0 is the
    # RLPD recipe; TD3+BC's alpha 2.5 corresponds to w = 0.4.
    actor_bc_weight: float = 0.0
    # The same pull toward a frozen anchor actor (`SACAgent.set_anchor`, e.g. the warm start) on every row
    # of the batch, online ones included: a trust region around a policy known to seat. 0: none.
    anchor_weight: float = 0.0
    # The anchor also holds the log-std: + this x MSE(log-std, the anchor's log-std) inside the same pull.
    # The mean-only anchor let the exploration widen freely where the critic is flat (entropy -22 -> -2
    # in a run that held the mean), so the actor's own online episodes missed the mouth. 0: the mean only.
    anchor_log_std_weight: float = 0.0
    # Pessimistic actor objective: the ensemble's mean Q minus this many standard deviations across its
    # members, so the actor is not drawn to actions only some critics like (where online RL has
    # collapsed: mean Q peaking, then falling). 0: the mean (RLPD).
    pessimism: float = 0.0
    # Pessimistic TD target: the target ensemble's mean Q' minus this many standard deviations across
    # all its members, in place of the random subset-min. The subset-min's pessimism grows with the
    # spread only through the subset size; this sets it directly. None: the subset-min (RLPD, unchanged).
    target_pessimism: float | None = None
    # The actor reads a frozen copy of the encoder from the online phase on (`SACAgent.freeze_actor_encoder`)
    # instead of the shared one the critic loss keeps training: the critic's updates (utd_ratio a step)
    # then cannot move the actor's mean. A clone of `search` loses half its seats to a constant action
    # bias of 0.003 (benchmarks/clone_sensitivity.py), and the shared encoder alone moved it by about 0.01.
    # False: the shared encoder (RLPD).
    actor_own_encoder: bool = False

    def __post_init__(self) -> None:
        if not 1 <= self.num_min_critics <= self.num_critics:
            raise ValueError(
                f"SACConfig.num_min_critics must be in [1, num_critics={self.num_critics}], got {self.num_min_critics}"
            )
        if self.utd_ratio < 1:
            raise ValueError(f"SACConfig.utd_ratio must be >= 1, got {self.utd_ratio}")
        if not 0.0 <= self.gamma < 1.0 or not 0.0 < self.tau <= 1.0:
            raise ValueError(f"SACConfig needs 0 <= gamma < 1 and 0 < tau <= 1, got {self.gamma}, {self.tau}")
        if self.actor_bc_weight < 0 or self.anchor_weight < 0 or self.anchor_log_std_weight < 0:
            raise ValueError(
                "SACConfig.actor_bc_weight, anchor_weight and anchor_log_std_weight must be >= 0"
            )
        if self.init_temperature <= 0:
            raise ValueError(f"SACConfig.init_temperature must be > 0, got {self.init_temperature}")
        if not (math.isfinite(self.pessimism) and self.pessimism >= 0):
            raise ValueError(f"SACConfig.pessimism must be finite and >= 0, got {self.pessimism}")
        if self.pessimism > 0 and self.num_critics < 2:
            raise ValueError("SACConfig.pessimism needs num_critics >= 2 (a spread across members)")
        k = self.target_pessimism
        if k is not None and not (isinstance(k, (int, float)) and math.isfinite(k) and k >= 0):
            raise ValueError(f"SACConfig.target_pessimism must be None or finite and >= 0, got {k!r}")
        if k is not None and self.num_critics < 2:
            raise ValueError("SACConfig.target_pessimism needs num_critics >= 2 (a spread across members)")


def _frozen_memo(module: nn.Module) -> dict[int, Any]:
    """deepcopy memo that shares (does not copy) frozen submodules and parameters, e.g. the trunk."""
    memo: dict[int, Any] = {id(p): p for p in module.parameters() if not p.requires_grad}
    for m in module.modules():
        params = list(m.parameters())
        if params and not any(p.requires_grad for p in params):
            memo[id(m)] = m
    return memo


def to_torch(tree: Any) -> Any:
    """numpy arrays (nested in dicts) -> tensors sharing their memory."""
    if isinstance(tree, Mapping):
        return {k: to_torch(v) for k, v in tree.items()}
    return torch.from_numpy(np.ascontiguousarray(tree))


def index_batch(tree: Any, i: int) -> Any:
    """Slice i of every array of a (nested) (G, ...) batch."""
    if isinstance(tree, Mapping):
        return {k: index_batch(v, i) for k, v in tree.items()}
    return tree[i]


class SACAgent:
    """Encoder (shared by the critics, trained by the critic loss), tanh-Gaussian actor on its detached
    output, batched critic ensemble, EMA targets of encoder and critics, learned temperature.

    `encoder` maps an obs dict of tensors to (B, encoder.out_dim); it may have `preprocess(obs)` (e.g.
    run a frozen trunk once so online and target encoders share its features). Frozen encoder
    parameters are shared with the target encoder, not copied."""

    def __init__(
        self, encoder: nn.Module, action_dim: int, config: SACConfig | None = None, seed: int = 0
    ) -> None:
        self.config = cfg = config or SACConfig()
        self.action_dim = int(action_dim)
        latent = int(cast(Any, encoder).out_dim)
        self.encoder = encoder
        with seeded(seed):
            self.actor = TanhGaussianActor(
                latent,
                action_dim,
                cfg.actor_hidden,
                cfg.action_low,
                cfg.action_high,
                cfg.log_std_min,
                cfg.log_std_max,
            )
            self.critic = CriticEnsemble(
                latent + action_dim,
                cfg.critic_hidden,
                cfg.num_critics,
                cfg.critic_layer_norm,
            )
        self.target_encoder = copy.deepcopy(encoder, memo=_frozen_memo(encoder))
        self.target_critic = copy.deepcopy(self.critic)
        for p in [*self.target_encoder.parameters(), *self.target_critic.parameters()]:
            p.requires_grad_(False)
        pairs = [
            (t, o)
            for tm, om in ((self.target_encoder, self.encoder), (self.target_critic, self.critic))
            for t, o in zip(tm.parameters(), om.parameters(), strict=True)
            if o.requires_grad
        ]
        self._ema_target, self._ema_online = [t for t, _ in pairs], [o for _, o in pairs]
        self.log_alpha = torch.tensor(math.log(cfg.init_temperature), requires_grad=True)
        critic_params = [p for p in [*encoder.parameters(), *self.critic.parameters()] if p.requires_grad]
        self.critic_opt = torch.optim.Adam(critic_params, lr=cfg.critic_lr, fused=True)
        self.actor_opt = torch.optim.Adam(self.actor.parameters(), lr=cfg.actor_lr, fused=True)
        self.temperature_opt = torch.optim.Adam([self.log_alpha], lr=cfg.temperature_lr, fused=True)
        self.target_entropy = -action_dim / 2 if cfg.target_entropy is None else float(cfg.target_entropy)
        self.generator = torch.Generator().manual_seed(int(seed))
        self.critic_updates = 0
        self.actor_updates = 0
        self.anchor: nn.ModuleDict | None = None
        self.actor_encoder: nn.Module | None = (
            None  # set by freeze_actor_encoder (SACConfig.actor_own_encoder)
        )

    def freeze_actor_encoder(self) -> None:
        """From now on the actor reads a frozen copy of the current encoder (the critics keep training
        theirs): its mean moves only by its own updates."""
        self.actor_encoder = copy.deepcopy(self.encoder, memo=_frozen_memo(self.encoder))
        for p in self.actor_encoder.parameters():
            p.requires_grad_(False)

    @property
    def policy_encoder(self) -> nn.Module:
        """The encoder the actor reads: its own frozen copy, or the shared one."""
        return self.actor_encoder if self.actor_encoder is not None else self.encoder

    def set_anchor(self) -> None:
        """Freeze a copy of the actor and the encoder it reads (`policy_encoder`) as the anchor of
        `SACConfig.anchor_weight`: the anchor's action is the actor's deterministic action now. The
        encoder is copied too: the critic loss keeps moving the shared one, and the anchor's head on
        moving features would drift with it."""
        encoder = self.policy_encoder
        self.anchor = nn.ModuleDict(
            {
                "encoder": copy.deepcopy(encoder, memo=_frozen_memo(encoder)),
                "actor": copy.deepcopy(self.actor),
            }
        )
        for p in self.anchor.parameters():
            p.requires_grad_(False)

    @torch.no_grad()
    def anchor_policy(self, obs: Mapping[str, Tensor]) -> tuple[Tensor, Tensor]:
        """The anchor's (deterministic action, pre-squash log-std) for a preprocessed batch."""
        assert self.anchor is not None
        mean, log_std = self.anchor["actor"](self.anchor["encoder"](obs))
        return cast(Any, self.anchor["actor"]).squash(mean), log_std

    @torch.no_grad()
    def sync_targets(self) -> None:
        """Target encoder and critics set to the online ones (after a warm start moved them)."""
        ema_update(self._ema_target, self._ema_online, 1.0)

    @property
    def alpha(self) -> float:
        return float(self.log_alpha.detach().exp())

    def preprocess(self, obs: Mapping[str, Tensor]) -> Mapping[str, Tensor]:
        """The encoder's `preprocess` (e.g. the frozen trunk, run once), if it has one."""
        pre = getattr(self.encoder, "preprocess", None)
        return pre(obs) if pre is not None else obs

    # --- acting -----------------------------------------------------------------------------------
    @torch.no_grad()
    def act(self, obs: Mapping[str, Any], deterministic: bool = False) -> np.ndarray:
        """An action (action_dim,) for one (unbatched) observation dict of numpy values."""
        batch = {k: torch.as_tensor(np.asarray(v)[None]) for k, v in obs.items()}
        return self.act_batch(batch, deterministic)[0]

    @torch.no_grad()
    def act_batch(self, obs: Mapping[str, Tensor], deterministic: bool = False) -> np.ndarray:
        z = self.policy_encoder(self.preprocess(obs))
        a = self.actor.deterministic(z) if deterministic else self.actor.sample(z, self.generator)[0]
        return a.numpy()

    # --- learning ---------------------------------------------------------------------------------
    @torch.no_grad()
    def td_target(self, batch: Mapping[str, Any], next_obs: Mapping[str, Tensor]) -> Tensor:
        """The TD target y (B,) of a batch whose `next_obs` is preprocessed (module docstring): the
        subset-min of the target critics, or their mean - k std with `target_pessimism` k."""
        cfg = self.config
        alpha = self.log_alpha.detach().exp()
        next_a, next_logp = self.actor.sample(self.policy_encoder(next_obs), self.generator)
        if cfg.target_pessimism is None:
            members = sample_subset(cfg.num_critics, cfg.num_min_critics, self.generator)
            zt = self.target_encoder(next_obs)
            next_q = self.target_critic(torch.cat([zt, next_a], -1), members=members).min(0).values
        else:
            zt = self.target_encoder(next_obs)
            next_q = mean_minus_spread(self.target_critic(torch.cat([zt, next_a], -1)), cfg.target_pessimism)
        if cfg.backup_entropy:
            next_q = next_q - alpha * next_logp
        mask = 1.0 - batch["terminated"].to(torch.float32)
        return batch["reward"].to(torch.float32) + cfg.gamma * mask * next_q

    def critic_step(self, batch: Mapping[str, Any]) -> dict[str, Tensor]:
        """One critic update on a (B, ...) batch of tensors, then the EMA step of the targets."""
        cfg = self.config
        obs, next_obs = self.preprocess(batch["obs"]), self.preprocess(batch["next_obs"])
        target = self.td_target(batch, next_obs)
        q = self.critic(torch.cat([self.encoder(obs), batch["action"]], -1))
        per_critic = (q - target).square().mean(1)
        loss = per_critic.mean()
        self.critic_opt.zero_grad(set_to_none=True)
        loss.backward()
        if cfg.grad_clip_norm is not None:
            nn.utils.clip_grad_norm_(self.critic_opt.param_groups[0]["params"], cfg.grad_clip_norm)
        self.critic_opt.step()
        ema_update(self._ema_target, self._ema_online, cfg.tau)
        self.critic_updates += 1
        qd = q.detach()
        return {
            "critic_loss_per": per_critic.detach(),
            "q_mean": qd.mean(),
            "q_ensemble_std": qd.std(0).mean() if cfg.num_critics > 1 else qd.new_zeros(()),
            "target_q_mean": target.mean(),
            "target_q_max": target.max(),
        }

    def actor_step(self, batch: Mapping[str, Any]) -> dict[str, Tensor]:
        """One actor update and one temperature update on a (B, ...) batch of tensors."""
        cfg = self.config
        obs = self.preprocess(batch["obs"])
        with torch.no_grad():
            z = self.encoder(obs)
            z_actor = z if self.actor_encoder is None else self.actor_encoder(obs)
        a, logp = self.actor.sample(z_actor, self.generator)
        members = self.critic(torch.cat([z, a], -1), detach=True)
        # The lower confidence bound of the ensemble with `pessimism`; the plain mean otherwise (one
        # member's std is NaN, and the default stays the RLPD objective op for op).
        q = mean_minus_spread(members, cfg.pessimism) if cfg.pessimism > 0 else members.mean(0)
        alpha = self.log_alpha.detach().exp()
        actor_loss = (alpha * logp - q).mean()
        bc = q.new_zeros(())
        if cfg.actor_bc_weight > 0 and "source" in batch:
            prior = batch["source"] == 0
            if bool(prior.any()):
                det = self.actor.deterministic(z_actor[prior])
                bc = (det - batch["action"][prior].to(det.dtype)).square().mean()
                actor_loss = actor_loss + cfg.actor_bc_weight * q.detach().abs().mean() * bc
        anchor = q.new_zeros(())
        if cfg.anchor_weight > 0 and self.anchor is not None:
            mean, log_std = self.actor(z_actor)
            held_action, held_log_std = self.anchor_policy(obs)
            anchor = (self.actor.squash(mean) - held_action).square().mean()
            if cfg.anchor_log_std_weight > 0:
                anchor = anchor + cfg.anchor_log_std_weight * (log_std - held_log_std).square().mean()
            actor_loss = actor_loss + cfg.anchor_weight * q.detach().abs().mean() * anchor
        self.actor_opt.zero_grad(set_to_none=True)
        actor_loss.backward()
        if cfg.grad_clip_norm is not None:
            nn.utils.clip_grad_norm_(self.actor.parameters(), cfg.grad_clip_norm)
        self.actor_opt.step()
        entropy = -logp.detach().mean()
        temperature_loss = self.log_alpha.exp() * (entropy - self.target_entropy)
        self.temperature_opt.zero_grad(set_to_none=True)
        temperature_loss.backward()
        self.temperature_opt.step()
        self.actor_updates += 1
        return {
            "actor_loss": actor_loss.detach(),
            "entropy": entropy,
            "temperature_loss": temperature_loss.detach(),
            "actor_q_mean": q.detach().mean(),
            "actor_bc_mse": bc.detach(),
            "actor_anchor_mse": anchor.detach(),
        }

    def update(self, batch: Mapping[str, Any]) -> dict[str, float]:
        """`utd_ratio` critic updates (one per slice of a (G, B, ...) numpy batch, G = utd_ratio) and one
        actor + temperature update on the last slice. Returns the learner-health metrics."""
        G = self.config.utd_ratio
        keys = ("obs", "action", "reward", "next_obs", "terminated", "source")
        tb = to_torch({k: batch[k] for k in keys if k in batch})
        if tb["action"].shape[0] != G or tb["action"].dim() != 3:
            raise ValueError(
                f"update needs a (utd_ratio={G}, B, ...) batch, got action {tuple(tb['action'].shape)}"
            )
        slices = [index_batch(tb, g) for g in range(G)]
        last = slices[-1] = {**slices[-1], "obs": self.preprocess(slices[-1]["obs"])}  # trunk once for both
        crit = [self.critic_step(b) for b in slices]
        act = self.actor_step(last)
        per = torch.stack([c["critic_loss_per"] for c in crit]).mean(0).tolist()
        out: dict[str, float] = {f"critic_loss/{i}": v for i, v in enumerate(per)}
        out["critic_loss"] = sum(per) / len(per)
        for k in ("q_mean", "q_ensemble_std", "target_q_mean", "target_q_max"):
            out[k] = float(torch.stack([c[k] for c in crit]).mean())
        out.update({k: float(v) for k, v in act.items()})
        out["alpha"] = self.alpha
        out["reward_mean"] = float(last["reward"].to(torch.float32).mean())
        out["terminal_fraction"] = float(last["terminated"].to(torch.float32).mean())
        out["critic_updates"] = float(self.critic_updates)
        out["actor_updates"] = float(self.actor_updates)
        return out

    # --- state --------------------------------------------------------------------------------------
    def state_dict(self) -> dict[str, Any]:
        """Everything a resumed run needs: networks, targets, optimizers, temperature, RNG, counters."""
        return {
            "format": FORMAT,
            "config": json.dumps(dataclasses.asdict(self.config), sort_keys=True),
            "action_dim": self.action_dim,
            "modules": {name: getattr(self, name).state_dict() for name in _MODULES},
            "log_alpha": self.log_alpha.detach().clone(),
            "optimizers": {name: getattr(self, name).state_dict() for name in _OPTIMIZERS},
            "generator": self.generator.get_state(),
            "counters": {"critic_updates": self.critic_updates, "actor_updates": self.actor_updates},
            "anchor": None if self.anchor is None else self.anchor.state_dict(),
            "actor_encoder": None if self.actor_encoder is None else self.actor_encoder.state_dict(),
        }

    def load_state_dict(self, state: Mapping[str, Any]) -> None:
        if state.get("format") != FORMAT:
            raise CheckpointError(f"agent state has format {state.get('format')!r}, expected {FORMAT!r}")
        mine = dataclasses.asdict(self.config)
        # Fields added since the checkpoint was written read as their defaults (which is what it ran).
        theirs = {**dataclasses.asdict(SACConfig()), **json.loads(state["config"])}
        diff = sorted(
            k for k in set(mine) | set(theirs) if json.dumps(mine.get(k)) != json.dumps(theirs.get(k))
        )
        if diff or state["action_dim"] != self.action_dim:
            raise CheckpointError(
                f"checkpoint was written with another SACConfig (fields {diff}, action_dim {state['action_dim']}); "
                "build the agent with the checkpoint's configuration"
            )
        for name in _MODULES:
            getattr(self, name).load_state_dict(state["modules"][name])
        with torch.no_grad():
            self.log_alpha.copy_(state["log_alpha"])
        for name in _OPTIMIZERS:
            getattr(self, name).load_state_dict(state["optimizers"][name])
        self.generator.set_state(state["generator"])
        self.critic_updates = int(state["counters"]["critic_updates"])
        self.actor_updates = int(state["counters"]["actor_updates"])
        self.anchor = None
        if state.get("anchor") is not None:
            self.set_anchor()
            assert self.anchor is not None  # set_anchor() sets it
            self.anchor.load_state_dict(state["anchor"])
        self.actor_encoder = None
        if state.get("actor_encoder") is not None:
            self.freeze_actor_encoder()
            assert self.actor_encoder is not None  # freeze_actor_encoder() sets it
            self.actor_encoder.load_state_dict(state["actor_encoder"])


_MODULES = ("encoder", "target_encoder", "actor", "critic", "target_critic")
_OPTIMIZERS = ("critic_opt", "actor_opt", "temperature_opt")


def train_step(agent: SACAgent, sampler: SymmetricSampler) -> dict[str, float]:
    """Sample `utd_ratio` symmetric batches and update: one env step's learning, with buffer sizes."""
    metrics = agent.update(sampler.sample(agent.config.utd_ratio))
    metrics.update({k: float(v) for k, v in sampler.sizes().items()})
    return metrics
