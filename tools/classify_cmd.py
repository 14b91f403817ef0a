"""`insertkit classify ...`: record labelled last-mile episodes, fit the stage and success classifiers
(see docs/classify.md)."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any, cast

import typer

from insertkit.errors import UsageError
from insertkit.tools.console import cli_console

if TYPE_CHECKING:
    from insertkit.lastmile.training.classify.record import RecordConfig

app = typer.Typer(no_args_is_help=True, help="The stage and success classifiers (HIL-SERL's two).")
console = cli_console()
JsonOption = Annotated[Path | None, typer.Option("--json", help="Write the summary as JSON.")]


def _write_json(path: Path | None, summary: dict) -> None:
    if path is not None:
        from insertkit.atomic import atomic_write_json

        atomic_write_json(path, summary)


def _record_config(
    episodes: int, seed: int, recipes: str, handoff: float, max_steps: int, **views: int
) -> RecordConfig:
    """The recorder's config from `record`'s and `reward`'s shared options (checked here)."""
    from insertkit.lastmile.training.classify.record import RecordConfig

    if seed < 0 or not 0.0 <= handoff <= 0.1:
        raise UsageError(f"--seed {seed} / --handoff {handoff}: use a seed >= 0 and a standoff in [0, 0.1] m")
    return RecordConfig(
        episodes=episodes,
        seed=seed,
        recipes=tuple(r.strip() for r in recipes.split(",") if r.strip()),
        handoff=handoff,
        max_steps=max_steps,
        **cast(dict[str, Any], views),
    )


@app.command("record")
def record(
    out: Annotated[Path, typer.Option(help="Folder for the episode shards and manifest.json.")],
    episodes: Annotated[int, typer.Option(help="Episodes in the set (a rerun resumes up to this).")] = 200,
    seed: Annotated[int, typer.Option(help="Seed of every episode (episode i: its own stream of it).")] = 0,
    recipes: Annotated[
        str,
        typer.Option(
            help="Comma-separated recipes, cycled: search, search_s1, search_s2, geometric_s1, geometric_s2."
        ),
    ] = "search,geometric_s1,search_s2,geometric_s2,search,search_s1",
    handoff: Annotated[float, typer.Option(help="Standoff before the port mouth at the start, m.")] = 0.04,
    max_steps: Annotated[int, typer.Option(help="Steps before an episode is cut (50 ms each).")] = 160,
    global_every: Annotated[
        int, typer.Option(help="Steps between global views (224 px, trunk features).")
    ] = 6,
    wrist_every: Annotated[int, typer.Option(help="Steps between wrist views' trunk features.")] = 2,
    global_zoom: Annotated[
        int, typer.Option(help="> 1: render the global view this much larger and crop 224 px around the TCP.")
    ] = 1,
    json_path: JsonOption = None,
) -> None:
    """Record last-mile episodes with per-step trunk features, F/T and privileged stage labels, and the
    privileged outcome per episode; one .npz shard per episode."""
    from tqdm import tqdm

    from insertkit.lastmile.training.classify.record import record_episodes

    config = _record_config(
        episodes,
        seed,
        recipes,
        handoff,
        max_steps,
        global_every=global_every,
        wrist_every=wrist_every,
        global_zoom=global_zoom,
    )
    bar = tqdm(total=episodes, desc="record", unit="episode", disable=None)

    def tick(row: dict) -> None:
        bar.n = row["index"] + 1
        bar.set_postfix_str(f"{row['recipe']} {row['plug_type']} {'seated' if row['seated'] else 'failed'}")
        bar.refresh()

    try:
        manifest = record_episodes(out, config, progress=tick)
    finally:
        bar.close()
    rows = manifest["episodes"]
    seated = sum(r["seated"] for r in rows)
    summary = {"out": str(out), "episodes": len(rows), "seated": seated, "failed": len(rows) - seated}
    console.print(f"wrote {out}: {len(rows)} episodes, {seated} seated, {len(rows) - seated} failed")
    _write_json(json_path, summary)


def _fit_options(epochs: int, seed: int, validation: float):
    from insertkit.lastmile.training.classify.heads import FitConfig

    if epochs < 1 or seed < 0 or not 0.0 < validation < 1.0:
        raise UsageError("--epochs must be >= 1, --seed >= 0 and --validation in (0, 1)")
    return FitConfig(epochs=epochs, seed=seed)


@app.command("stages")
def stages(
    data: Annotated[Path, typer.Option(help="A set of `insertkit classify record`.")],
    out: Annotated[Path, typer.Option(help="Folder for the model (head.pt, manifest.json).")],
    epochs: Annotated[int, typer.Option(help="Passes over the training frames.")] = 60,
    seed: Annotated[int, typer.Option(help="Seed of the episode split and the fit.")] = 0,
    validation: Annotated[float, typer.Option(help="Share of the episodes held out.")] = 0.25,
    json_path: JsonOption = None,
) -> None:
    """Fit the stage classifier (global view -> approach/align/search/insert) on an episode split and
    print its validation accuracy and confusion matrix."""
    from insertkit.lastmile.training.classify.record import EpisodeSet
    from insertkit.lastmile.training.classify.stage import StageFitConfig, fit_stages, save_stage_model
    from insertkit.lastmile.training.stages import STAGES

    config = StageFitConfig(validation_fraction=validation, fit=_fit_options(epochs, seed, validation))
    dataset = EpisodeSet(data)
    head, m = fit_stages(dataset, config)
    save_stage_model(out, head, dataset, m, config)
    console.print(
        f"wrote {out}: validation accuracy {m['validation_accuracy']:.3f} on {m['validation_frames']} frames "
        f"of {len(m['validation_episodes'])} episodes (majority stage {m['majority_accuracy']:.3f}, train "
        f"{m['train_accuracy']:.3f})"
    )
    console.print("confusion (rows true, columns predicted): " + " ".join(STAGES))
    for name, row in zip(STAGES, m["confusion"]["counts"], strict=True):
        console.print(f"{name:>9} " + " ".join(f"{v:6d}" for v in row))
    _write_json(json_path, m)


@app.command("success")
def success(
    data: Annotated[Path, typer.Option(help="A set of `insertkit classify record`.")],
    out: Annotated[Path, typer.Option(help="Folder for the model (head.pt, manifest.json).")],
    epochs: Annotated[int, typer.Option(help="Passes over the training frames.")] = 40,
    seed: Annotated[int, typer.Option(help="Seed of the episode split and the fit.")] = 0,
    validation: Annotated[float, typer.Option(help="Share of the episodes held out.")] = 0.25,
    ft_window: Annotated[int, typer.Option(help="Steps of F/T history the classifier reads.")] = 4,
    confirm: Annotated[int, typer.Option(help="Consecutive seated frames before the verdict.")] = 2,
    json_path: JsonOption = None,
) -> None:
    """Fit the success classifier (wrist views + F/T -> seated) on an episode split; print its
    precision and recall on the held-out episodes and its reward against the simulator's event."""
    from insertkit.lastmile.training.classify.record import EpisodeSet
    from insertkit.lastmile.training.classify.success import (
        SuccessFitConfig,
        fit_success,
        save_success_model,
    )

    if ft_window < 1 or confirm < 1:
        raise UsageError(f"--ft-window {ft_window} / --confirm {confirm}: use 1 or more")
    config = SuccessFitConfig(
        validation_fraction=validation,
        ft_window=ft_window,
        confirm=confirm,
        fit=_fit_options(epochs, seed, validation),
    )
    dataset = EpisodeSet(data)
    head, m = fit_success(dataset, config)
    save_success_model(out, head, dataset, m, config)
    f, e, r = m["frames"], m["episodes"], m["reward"]
    console.print(
        f"wrote {out}: held-out frames precision {f['precision']:.3f} recall {f['recall']:.3f} "
        f"(tp {f['tp']} fp {f['fp']} fn {f['fn']} tn {f['tn']})"
    )
    console.print(
        f"episodes: precision {e['precision']:.3f} recall {e['recall']:.3f}; reward agreement with the "
        f"simulator's event {r['agreement']:.3f} on {r['seated_episodes'] + r['failed_episodes']} episodes, "
        f"{r['false_positives']} false positive(s), {r['false_negatives']} false negative(s)"
    )
    _write_json(
        json_path, {k: v for k, v in m.items() if k != "per_episode"} | {"per_episode": m["per_episode"]}
    )


@app.command("reward")
def reward(
    model: Annotated[Path, typer.Option(help="A success classifier of `insertkit classify success`.")],
    episodes: Annotated[int, typer.Option(help="Fresh recipe episodes to run.")] = 24,
    seed: Annotated[int, typer.Option(help="Seed of the episodes (apart from the training set's).")] = 1,
    recipes: Annotated[str, typer.Option(help="Comma-separated recipes, cycled (as `record`).")] = (
        "search,geometric_s1,search_s2,geometric_s2,search,search_s1"
    ),
    handoff: Annotated[float, typer.Option(help="Standoff before the port mouth at the start, m.")] = 0.04,
    max_steps: Annotated[int, typer.Option(help="Steps before an episode is cut (50 ms each).")] = 160,
    json_path: JsonOption = None,
) -> None:
    """Run the success classifier at every step of fresh episodes and compare the reward it would pay
    with the simulator's insertion event on the same episodes (agreement, false positives, premature)."""
    from tqdm import tqdm

    from insertkit.lastmile.training.classify.success import SuccessDetector, evaluate_online

    config = _record_config(episodes, seed, recipes, handoff, max_steps)
    detector = SuccessDetector(model)
    bar = tqdm(total=episodes, desc="reward", unit="episode", disable=None)
    try:
        m = evaluate_online(detector, config, lambda row: bar.update(1))
    finally:
        bar.close()
    r = m["reward"]
    console.print(
        f"{episodes} episodes ({r['seated_episodes']} seated by the simulator): reward agreement "
        f"{r['agreement']:.3f}, {r['false_positives']} false positive(s), {r['false_negatives']} false "
        f"negative(s), {r['premature']} verdict(s) with the tip not at the seat; median lead over the event "
        f"{r['median_lead_steps']} steps"
    )
    _write_json(json_path, m)
