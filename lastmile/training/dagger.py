"""DAgger rounds of the warm start: the cloned actor drives, the teacher labels where it went.

Behaviour cloning learns the teacher's actions on the teacher's own states; a clone's small errors take
it to states the teacher never visited (a spiral a little wider than the teacher's, a press a little
softer), where it has no data and errors compound. DAgger (Ross et al. 2011) fixes that: run the clone
deterministically, as deployed, with the teacher in shadow (told the executed command every step, so
its action is what it would do from the clone's state), aggregate those labels with everything before,
and clone again. The teacher here is a deploy-input plugin (`search`), so the clone that results needs
nothing privileged.

Labels are not what was executed, so they only ever feed cloning; the prior that the critic and the
online batches read keeps the teacher's own episodes alone.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from insertkit.errors import InsertkitError
from insertkit.lastmile.learned import Featurizer
from insertkit.lastmile.rl.replay import ReplayBuffer
from insertkit.lastmile.rl.sac import SACAgent
from insertkit.lastmile.training.prior import add_transitions
from insertkit.lastmile.training.rollout import Rollout, Takeover
from insertkit.lastmile.training.warmstart import WarmStartConfig, prior_updates


class DaggerError(InsertkitError, ValueError):
    """DAgger cannot run as configured (names the field and the fix)."""


@dataclass(frozen=True)
class DaggerConfig:
    rounds: int = 0  # 0: no DAgger
    episodes: int = 20  # clone episodes per round, labelled by the teacher in shadow
    updates: int = 1000  # cloning updates on the aggregate after each round

    def __post_init__(self) -> None:
        if self.rounds < 0 or self.episodes < 1 or self.updates < 1:
            raise DaggerError(
                f"DaggerConfig.rounds must be >= 0 and episodes, updates >= 1; got {self.rounds}, "
                f"{self.episodes}, {self.updates}"
            )


def aggregate(prior: ReplayBuffer, rows: list[tuple]) -> ReplayBuffer:
    """A new buffer with the prior's rows and then `rows` (the prior is left as it is)."""
    out = ReplayBuffer(prior.obs_specs, prior.action_dim, len(prior) + len(rows))
    if len(prior):
        b = prior.gather(np.arange(len(prior)))
        out.add_batch(b["obs"], b["action"], b["reward"], b["next_obs"], b["terminated"], b["truncated"])
    add_transitions(out, rows)
    return out


def dagger(
    agent: SACAgent,
    rollout: Rollout,
    featurizer: Featurizer,
    teacher: Callable[[], Takeover],
    prior: ReplayBuffer,
    config: DaggerConfig,
    clone: WarmStartConfig,
    batch_size: int,
    stratify: str | None,
    seed: int,
    progress: Callable[[str, dict[str, Any]], None] = lambda event, data: None,
) -> list[dict[str, float]]:
    """`config.rounds` rounds: `episodes` deterministic clone episodes from fresh handoffs (episode
    seeds from `seed`) labelled by `teacher`, then `updates` cloning steps of actor and encoder on the
    prior plus every label so far. One row per round: how the clone did before its update (full seats,
    mean Tier 3) and the cloning losses after it."""
    if config.rounds and len(prior) == 0:
        raise DaggerError(
            "DAgger clones the prior and its labels: pass --expert-prior N with --dagger-rounds"
        )
    labels: list[tuple] = []
    log: list[dict[str, float]] = []
    for r in range(config.rounds):
        results = [
            rollout.episode(
                r * config.episodes + i,
                lambda x: agent.act(x, deterministic=True),
                featurizer,
                seed,
                shadow=teacher,
            )
            for i in range(config.episodes)
        ]
        for res in results:
            labels += res.transitions
        metrics = prior_updates(
            agent,
            aggregate(prior, labels),
            config.updates,
            batch_size,
            stratify,
            seed + r,
            clone.nll_weight,
            clone.lr,
            critic=False,
        )
        row = {
            "round": float(r),
            "full": float(sum(res.tier3_kind == "full" for res in results)),
            "episodes": float(len(results)),
            "mean_tier3": float(np.mean([res.tier3 for res in results])),
            "labels": float(len(labels)),
            **{k: v for k, v in metrics[-1].items() if k != "step"},
        }
        log.append(row)
        progress("dagger", row)
    return log


__all__ = ["DaggerConfig", "DaggerError", "aggregate", "dagger"]
