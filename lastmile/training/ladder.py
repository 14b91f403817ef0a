"""The evaluation ladder: the axial base alone, the exported initial and trained actors and any plugin,
run from the handoff in the last-mile env on the same fresh trials.

`evaluate_actor` is also the held-out evaluation that selects the trainer's best checkpoint.
"""

from __future__ import annotations

import os
import shutil
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from insertkit.lastmile.learned import KINDS, Featurizer, LearnedLastMile
from insertkit.lastmile.training.config import (
    BEST_RUNG,
    EVAL_SEED_OFFSET,
    LADDER_HANDOFF,
    LADDER_PRIVILEGED,
    SELECT_SEED_OFFSET,
    SELECTION_CSV,
    TrainConfig,
)
from insertkit.lastmile.training.rollout import EpisodeResult, ExpertTakeover, Rollout, Takeover, ladder_row
from insertkit.lastmile.training.runlog import append_csv

# The exported actors of a run folder by rung: the initial, the last checkpoint's, the held-out best.
DEPLOY_DIRS = {"initial": "deploy_initial", "trained": "deploy", BEST_RUNG: "deploy_best"}
BEST_DEPLOY = DEPLOY_DIRS[BEST_RUNG]


def evaluate_actor(
    rollout: Rollout,
    actor: Callable[[Any], Any],
    featurizer: Featurizer,
    episodes: Sequence[int],
    seed: int,
    takeover: Callable[[], Takeover] = ExpertTakeover,
    intervene_after: int | None = None,
) -> list[EpisodeResult]:
    """`actor` from fresh handoffs `episodes` of the trial stream `seed`, nothing recorded."""
    return [
        rollout.episode(
            i,
            actor,
            featurizer,
            seed,
            intervene_after=intervene_after,
            record=False,
            use_features=False,
            takeover=takeover,
        )
        for i in episodes
    ]


def evaluate_ladder(
    config: TrainConfig,
    logdir: Path,
    rollout: Rollout,
    plugin: Callable[[str], Callable[[], Takeover]],
    progress: Callable[[str, dict[str, Any]], None],
) -> dict[str, Any]:
    """Every rung of `config.ladder_rungs` on the same fresh trials, each labelled with the ground truth
    its simulated handoff reads. `plugin(name)` makes a plugin rung's takeover."""
    c = config
    out: dict[str, Any] = {
        "episodes": c.eval_episodes,
        "handoff_m": c.handoff,
        "seed": c.seed,
        "privileged": list(LADDER_PRIVILEGED),
        "handoff": LADDER_HANDOFF,
    }
    if c.eval_episodes == 0:
        return out
    rungs = list(c.ladder_rungs)
    if c.select_episodes and BEST_RUNG not in rungs and (logdir / BEST_DEPLOY).is_dir():
        rungs.append(BEST_RUNG)  # the selected checkpoint beside the last one
    for name in rungs:
        takeover, after = ExpertTakeover, None
        if name in DEPLOY_DIRS:
            deployed = LearnedLastMile(logdir / DEPLOY_DIRS[name])
            actor, feat = deployed.actor_action, deployed.featurizer
        else:  # the base alone, or a plugin from the handoff through the base's featurizer
            actor, feat = (lambda x: np.zeros(6)), Featurizer(KINDS["residual_sac"], c.base, residual=True)
            if name != "axial_base":
                takeover, after = plugin(name), 0
        results = evaluate_actor(
            rollout, actor, feat, range(c.eval_episodes), c.seed + EVAL_SEED_OFFSET, takeover, after
        )
        out[name] = {**ladder_row(results), "privileged": list(LADDER_PRIVILEGED)}
        progress("eval", {"rung": name, **out[name]})
    return out


def select_checkpoint(
    config: TrainConfig,
    logdir: Path,
    rollout: Rollout,
    deploy: str,
    episode: int,
    env_steps: int,
    best: dict[str, Any] | None,
    progress: Callable[[str, dict[str, Any]], None],
) -> dict[str, Any]:
    """The held-out evaluation of the deterministic actor in `logdir/deploy` (`select_episodes` trials of
    their own seeds); kept in deploy_best/ if it seats more (ties: a higher mean Tier 3) than `best`, the
    best so far, which this returns updated. Each evaluation is a row of selection.csv."""
    c = config
    actor = LearnedLastMile(logdir / deploy)
    results = evaluate_actor(
        rollout, actor.actor_action, actor.featurizer, range(c.select_episodes), c.seed + SELECT_SEED_OFFSET
    )
    row = ladder_row(results)
    score = {"episode": episode, "env_steps": env_steps, "full": row["full"], "n": row["n"]}
    score["mean_tier3"] = row["mean_tier3"]
    better = best is None or (score["full"], score["mean_tier3"]) > (best["full"], best["mean_tier3"])
    if better:
        copy_tree(logdir / deploy, logdir / BEST_DEPLOY)
    append_csv(logdir / SELECTION_CSV, {**score, "selected": int(better)})
    progress("select", {**score, "selected": better})
    return score if better else best


def copy_tree(src: Path, dst: Path) -> None:
    """Replace the folder `dst` by a copy of `src` through a temporary sibling (never half-written)."""
    tmp = dst.with_name(f".tmp-{dst.name}-{os.getpid()}")
    shutil.rmtree(tmp, ignore_errors=True)
    shutil.copytree(src, tmp)
    old = dst.with_name(f".old-{dst.name}-{os.getpid()}")
    if dst.exists():
        os.replace(dst, old)
    os.replace(tmp, dst)
    shutil.rmtree(old, ignore_errors=True)
