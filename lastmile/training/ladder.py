"""The evaluation ladder: the axial base alone, the exported initial and trained actors and any plugin,
on the same fresh trials, from one of two handoffs (`TrainConfig.eval_handoff`):

- `deploy` (the default): each rung is a last-mile plugin run by the staged pipeline with the deployable
  estimators, what `insertkit episode --policy NAME` runs. The staged pipeline is a higher layer
  (episodes), so the trainer is handed it (`StagedRungs`, e.g. `insertkit.episodes.rungs.StagedRungs`);
- `privileged`: from the last-mile env's handoff, simulated from the true port and grasp plus noise.

Every rung is labelled with the ground truth it read. `select_checkpoint` is the held-out evaluation
that selects the trainer's best checkpoint, from the handoffs of `TrainConfig.select_handoff`
(privileged by default, whatever the ladder's; `deploy`: the staged pipeline, as a rung).
"""

from __future__ import annotations

import csv
import os
import shutil
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, cast

import numpy as np

from insertkit.board.config import Trial, random_trial
from insertkit.lastmile.learned import KINDS, Featurizer, LearnedLastMile
from insertkit.lastmile.training.config import (
    BEST_RUNG,
    EVAL_SEED_OFFSET,
    LADDER_HANDOFF,
    LADDER_PRIVILEGED,
    SELECT_SEED_OFFSET,
    SELECTION_CSV,
    TrainConfig,
    TrainingError,
)
from insertkit.lastmile.training.rollout import (
    EpisodeResult,
    ExpertTakeover,
    Rollout,
    Takeover,
    episode_seed,
    ladder_row,
)
from insertkit.lastmile.training.runlog import append_csv

# The exported actors of a run folder by rung: the initial, the last checkpoint's, the held-out best.
DEPLOY_DIRS = {"initial": "deploy_initial", "trained": "deploy", BEST_RUNG: "deploy_best"}
BEST_DEPLOY = DEPLOY_DIRS[BEST_RUNG]
# The axial base alone as a deploy artifact (a residual_sac actor whose mean is zero), so the staged
# pipeline runs that rung through the `residual_sac` plugin like any other.
AXIAL_BASE_DEPLOY = "deploy_axial_base"
DEPLOY_HANDOFF = (
    "the staged pipeline's (estimate, approach, re-track, descend to the standoff), as `insertkit episode "
    "--policy NAME` runs it"
)


@dataclass(frozen=True)
class RungRequest:
    """One rung through the staged pipeline: the plugin `lastmile` made with `options`, handed over at the
    standoff `handoff` (m) for `time_cap` s, on `trials` (trial i seeded `seed + i`)."""

    rung: str
    lastmile: str
    options: tuple[tuple[str, Any], ...]
    trials: tuple[Trial, ...]
    seed: int
    handoff: float
    time_cap: float
    image_size: int


@dataclass(frozen=True)
class RungEpisode:
    """What the ladder keeps of one staged episode (`abort_reason`: why it has no score)."""

    plug_type: str
    tier3: float
    tier3_kind: str
    abort_reason: str | None = None
    total: float = 0.0  # the challenge's total (Tier 1 + 2 + 3); 0 without a score


@dataclass(frozen=True)
class RungRun:
    """A rung's staged episodes, the estimators the pipeline recorded, the ground truth it read."""

    episodes: list[RungEpisode]
    estimators: dict[str, str]
    privileged: list[str]


# Runs a rung's episodes through the staged pipeline (`insertkit.episodes.rungs.StagedRungs`), calling
# the second argument with the count finished after each (a staged episode takes seconds: progress).
StagedRungs = Callable[[RungRequest, Callable[[int], None]], RungRun]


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


def plugin_options(config: TrainConfig, name: str) -> tuple[tuple[str, Any], ...]:
    """The keyword arguments of plugin `name`: the prior policy's options on its rung, none otherwise."""
    return config.prior_options if name == config.prior_policy else ()


def ladder_trials(config: TrainConfig, seed: int, n: int | None = None) -> tuple[Trial, ...]:
    """The boards of the env's episodes 0..n-1 (default `eval_episodes`) of stream `seed` (its first draw
    after `reset(seed=episode_seed(seed, i))`; the env redraws a board whose handoff is out of reach), so a
    staged rung runs the boards a privileged rung runs."""
    plug = config.env_config().plug_type
    count = config.eval_episodes if n is None else n
    return tuple(
        random_trial(np.random.default_rng(episode_seed(seed, i)), plug, name=f"eval_{i}")
        for i in range(count)
    )


def check_staged(config: TrainConfig, staged: StagedRungs | None) -> None:
    """A deploy ladder with episodes, or a deploy selection, needs the staged pipeline handed in."""
    for field, episodes in (
        ("eval_handoff", config.eval_episodes),
        ("select_handoff", config.select_episodes),
    ):
        if getattr(config, field) == "deploy" and episodes and staged is None:
            raise TrainingError(
                f"TrainConfig.{field} 'deploy' runs its trials through the staged pipeline: pass "
                "Trainer(..., staged=insertkit.episodes.rungs.StagedRungs()) (the CLI does), or "
                f"{field} 'privileged'"
            )


def evaluate_ladder(
    config: TrainConfig,
    logdir: Path,
    rollout: Rollout,
    plugin: Callable[[str], Callable[[], Takeover]],
    progress: Callable[[str, dict[str, Any]], None],
    staged: StagedRungs | None = None,
) -> dict[str, Any]:
    """Every rung of `config.ladder_rungs` on the same fresh trials, each labelled with the ground truth
    it read and the handoff it started from (module docstring). `plugin(name)` makes a plugin rung's
    takeover (privileged handoffs); `staged` runs a rung through the staged pipeline (deploy handoffs)."""
    c = config
    deploy = c.eval_handoff == "deploy"
    check_staged(c, staged)
    out: dict[str, Any] = {
        "episodes": c.eval_episodes,
        "handoff_m": c.handoff,
        "seed": c.seed,
        "eval_handoff": c.eval_handoff,
        "privileged": [] if deploy else list(LADDER_PRIVILEGED),
        "handoff": DEPLOY_HANDOFF if deploy else LADDER_HANDOFF,
    }
    if c.select_episodes:  # the checkpoint evaluations' handoffs (`select_checkpoint`)
        out["selection"] = {
            "eval_handoff": c.select_handoff,
            "privileged": _selection_privileged(logdir)
            if c.select_handoff == "deploy"
            else list(LADDER_PRIVILEGED),
        }
    if c.eval_episodes == 0:
        return out
    rungs = list(c.ladder_rungs)
    if c.select_episodes and BEST_RUNG not in rungs and (logdir / BEST_DEPLOY).is_dir():
        rungs.append(BEST_RUNG)  # the selected checkpoint beside the last one
    seed = c.seed + EVAL_SEED_OFFSET
    trials = ladder_trials(c, seed) if deploy else ()
    for name in rungs:
        t0 = time.perf_counter()
        if deploy:
            assert staged is not None
            row = _staged_rung(c, logdir, name, staged, trials, seed, progress)
        else:
            row = _privileged_rung(c, logdir, name, rollout, plugin, seed)
        row["seconds_per_episode"] = (time.perf_counter() - t0) / c.eval_episodes
        out[name] = row
        progress("eval", {"rung": name, **row})
    if deploy:  # a privileged-by-design plugin (gt_pose) on a deploy ladder
        out["privileged"] = _ordered_labels({lab for name in rungs for lab in out[name]["privileged"]})
    return out


def _privileged_rung(
    c: TrainConfig,
    logdir: Path,
    name: str,
    rollout: Rollout,
    plugin: Callable[[str], Callable[[], Takeover]],
    seed: int,
) -> dict[str, Any]:
    """A rung from the last-mile env's simulated handoff."""
    takeover: Callable[[], Takeover]
    takeover, after = ExpertTakeover, None
    if name in DEPLOY_DIRS:
        deployed = LearnedLastMile(logdir / DEPLOY_DIRS[name])
        actor, feat = deployed.actor_action, deployed.featurizer
    else:  # the base alone, or a plugin from the handoff through the base's featurizer
        actor, feat = (lambda x: np.zeros(6)), Featurizer(KINDS["residual_sac"], c.base, residual=True)
        if name != "axial_base":
            takeover, after = plugin(name), 0
    results = evaluate_actor(rollout, actor, feat, range(c.eval_episodes), seed, takeover, after)
    return {**ladder_row(results), "eval_handoff": "privileged", "privileged": list(LADDER_PRIVILEGED)}


def staged_plugin(config: TrainConfig, logdir: Path, name: str) -> tuple[str, tuple[tuple[str, Any], ...]]:
    """(the last-mile plugin, its options) the staged pipeline runs for rung `name`."""
    if name == "axial_base":
        return "residual_sac", (("path", str(logdir / AXIAL_BASE_DEPLOY)),)
    if name in DEPLOY_DIRS:
        return config.policy, (("path", str(logdir / DEPLOY_DIRS[name])),)
    return name, plugin_options(config, name)


TRIAL_SCORES = "trial_scores"  # the tie-break's per-trial values of a selection, in trial order


def _staged_rung(
    c: TrainConfig,
    logdir: Path,
    name: str,
    staged: StagedRungs,
    trials: tuple[Trial, ...],
    seed: int,
    progress: Callable[[str, dict[str, Any]], None],
    label: str | None = None,
) -> dict[str, Any]:
    """A rung through the staged pipeline: the plugin's time cap is the env's episode length. `label`
    names it in progress and errors (default: the rung)."""
    lastmile, options = staged_plugin(c, logdir, name)
    time_cap = c.max_episode_steps * c.env_config().policy_dt
    shown = label or name
    req = RungRequest(shown, lastmile, options, trials, seed, c.handoff, time_cap, c.image_size)
    run = staged(req, lambda done: progress("eval_episode", {"rung": shown, "done": done, "n": len(trials)}))
    aborted = [e.abort_reason for e in run.episodes if e.abort_reason is not None]
    if run.episodes and len(aborted) == len(run.episodes):  # a broken setup, not a policy's failure
        raise TrainingError(
            f"ladder rung {shown!r}: every staged episode aborted ({aborted[0]}); fix that, or evaluate with "
            "privileged handoffs (--eval-handoff / --select-handoff privileged)"
        )
    return {
        **ladder_row(run.episodes),  # type: ignore[arg-type]  # the fields ladder_row reads
        "mean_total": float(np.mean([e.total for e in run.episodes])) if run.episodes else 0.0,
        "trial_totals": [float(e.total) for e in run.episodes],  # per trial, for paired comparisons
        "aborted": len(aborted),
        "eval_handoff": "deploy",
        "lastmile": lastmile,
        **run.estimators,
        "privileged": list(run.privileged),
    }


def select_checkpoint(
    config: TrainConfig,
    logdir: Path,
    rollout: Rollout,
    deploy: str,
    episode: int,
    env_steps: int,
    best: dict[str, Any] | None,
    progress: Callable[[str, dict[str, Any]], None],
    staged: StagedRungs | None = None,
) -> dict[str, Any]:
    """The held-out evaluation of the deterministic actor in `logdir/deploy` (`select_episodes` trials of
    their own seeds, from `select_handoff`'s handoffs: privileged, or the staged pipeline through
    `staged`); kept in deploy_best/ if it seats more (ties: a higher mean Tier 3) than `best`, the best so
    far, which this returns updated; from the staged pipeline, ties go to the higher mean total (the
    challenge's score: Tier 3 alone saturates there, a seated trial scores 75). Each evaluation is a row of
    selection.csv."""
    c = config
    seed = c.seed + SELECT_SEED_OFFSET
    if c.select_handoff == "deploy":
        check_staged(c, staged)
        assert staged is not None
        rung = {folder: name for name, folder in DEPLOY_DIRS.items()}[deploy]
        trials = ladder_trials(c, seed, c.select_episodes)
        row = _staged_rung(c, logdir, rung, staged, trials, seed, progress, label="select")
        privileged, tie, per_trial = list(row["privileged"]), "mean_total", row["trial_totals"]
    else:
        actor = LearnedLastMile(logdir / deploy)
        results = evaluate_actor(
            rollout, actor.actor_action, actor.featurizer, range(c.select_episodes), seed
        )
        row = ladder_row(results)
        privileged, tie = list(LADDER_PRIVILEGED), "mean_tier3"  # handoffs simulated from the truth
        per_trial = [float(r.tier3) for r in results]
    score = {"episode": episode, "env_steps": env_steps, "full": row["full"], "n": row["n"]}
    score["mean_tier3"] = row["mean_tier3"]
    score[tie] = row[tie]  # the tie-break (staged: the mean total, a column of its own)
    margin_se = paired_margin_se(per_trial, best.get(TRIAL_SCORES) if best else None)
    better = best is None or wins_selection(score, best, tie, c.select_margin, margin_se)
    if better:
        copy_tree(logdir / deploy, logdir / BEST_DEPLOY)
    labels = {"privileged": "; ".join(privileged)}
    path = logdir / SELECTION_CSV
    if path.exists() and "privileged" not in _header(path):  # a run resumed from before the column
        labels = {}
    append_csv(path, {**score, "selected": int(better), **labels})
    progress("select", {**score, "selected": better, "privileged": privileged, "margin_se": margin_se})
    score[TRIAL_SCORES] = per_trial  # kept with the best (in the checkpoint's state), not a CSV column
    return score if better else cast(dict[str, Any], best)  # not better: there is a best


def paired_margin_se(mine: Sequence[float], theirs: Sequence[float] | None) -> float | None:
    """The challenger's paired gain over the best on the same trials, in standard errors of the per-trial
    differences (inf for a gain with no spread; None without comparable trials: a first selection, or a
    best from a run that kept no per-trial values)."""
    if theirs is None or len(theirs) != len(mine) or len(mine) < 2:
        return None
    d = np.subtract(mine, theirs, dtype=float)
    se = float(np.std(d, ddof=1) / np.sqrt(d.size))
    gain = float(d.mean())
    if se == 0.0:
        return 0.0 if gain == 0.0 else float(np.copysign(np.inf, gain))
    return gain / se


def wins_selection(
    score: Mapping[str, Any], best: Mapping[str, Any], tie: str, margin: float, margin_se: float | None
) -> bool:
    """More seats win; on a tie, the tie-break's gain must exceed `margin` paired standard errors
    (`margin_se`, `paired_margin_se`), or with margin 0 (or no paired trials) simply be positive."""
    if score["full"] != best["full"]:
        return bool(score["full"] > best["full"])
    if margin <= 0 or margin_se is None:
        return bool(score[tie] > best[tie])
    return margin_se > margin


def _selection_privileged(logdir: Path) -> list[str]:
    """The ground truth a deploy selection's staged episodes read, from selection.csv's rows."""
    path = logdir / SELECTION_CSV
    if not path.is_file():
        return []
    with path.open(newline="") as f:
        seen = {lab for r in csv.DictReader(f) for lab in (r.get("privileged") or "").split("; ") if lab}
    return _ordered_labels(seen)


def _ordered_labels(seen: set[str]) -> list[str]:
    """Privileged labels in LADDER_PRIVILEGED's order, any others after them, sorted."""
    return [lab for lab in LADDER_PRIVILEGED if lab in seen] + sorted(seen - set(LADDER_PRIVILEGED))


def _header(path: Path) -> list[str]:
    with path.open(newline="") as f:
        return next(csv.reader(f), [])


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
