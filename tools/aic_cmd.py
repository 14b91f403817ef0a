"""`insertkit aic run`: a challenge policy (an `aic_model.policy.Policy` subclass), unmodified, in the cell."""

from __future__ import annotations

import math
import sys
from pathlib import Path
from typing import Annotated

import typer

from insertkit.errors import UsageError
from insertkit.tools.console import cli_console, table_console

app = typer.Typer(no_args_is_help=True, help="The AIC bridge: run challenge policies in the embedded cell.")
console = cli_console()


@app.command("run")
def run(
    policy: Annotated[
        str,
        typer.Argument(
            help="What the challenge's `policy` parameter takes: a dotted module name on the Python path "
            "whose class of the same name is the policy (e.g. aic_example_policies.ros.WaveArm, "
            "insertkit.aic.StagedPolicy)."
        ),
    ],
    out: Annotated[Path, typer.Option(help="Folder for scoring.yaml, results.json and the policy logs.")],
    config: Annotated[
        str | None,
        typer.Option(help="Trial config: a packaged name (aic_sample) or an AIC trial YAML."),
    ] = None,
    trials: Annotated[int, typer.Option(help="Number of random trials (without --config).")] = 3,
    plug: Annotated[
        str, typer.Option(help="Random trials' plug type: sfp, sc, mixed, or balanced (alternating).")
    ] = "balanced",
    seed: Annotated[
        int, typer.Option(help="Seed of the random trials and of trial i's noise (seed + i).")
    ] = 0,
    ground_truth: Annotated[
        bool,
        typer.Option(
            "--ground-truth/--no-ground-truth",
            help="Publish the ground-truth TF frames on the node's _tf_buffer (the challenge's "
            "ground_truth:=true): base_link, task_board/<module>/<port>_link, <cable>/<plug>_link, "
            "gripper/tcp. Off: no frame exists.",
        ),
    ] = False,
    charge_wall_time: Annotated[
        bool,
        typer.Option(
            "--charge-wall-time/--no-charge-wall-time",
            help="Advance the simulated clock by the wall time the policy spends between calls, as the "
            "challenge's real-time simulation does (default on).",
        ),
    ] = True,
    camera_scale: Annotated[
        float, typer.Option(help="Wrist image scale (1.0: the challenge's 1152 x 1024; CameraInfo follows).")
    ] = 0.25,
    time_limit: Annotated[
        float | None,
        typer.Option(
            help="Seconds a goal has, instead of the task's time_limit (at most that); for quick runs."
        ),
    ] = None,
    path: Annotated[
        list[Path] | None,
        typer.Option(help="Folder put on the Python path to find the policy's package, repeatable."),
    ] = None,
    clock_at_goal: Annotated[
        float | None,
        typer.Option(
            help="What the node's clock (sim time since the simulator launched) reads when the goal is "
            "sent; default: the engine's own sim-time waits before a goal plus the cell's settle (1.4 s)."
        ),
    ] = None,
    workers: Annotated[int, typer.Option(help="Parallel worker processes (spawned).")] = 1,
    grasp_noise: Annotated[
        bool,
        typer.Option("--grasp-noise/--no-grasp-noise", help="Eval-style grasp noise (~2 mm, 0.04 rad)."),
    ] = True,
    echo_log: Annotated[
        bool, typer.Option("--echo-log", help="Print the policy's log lines as they come.")
    ] = False,
) -> None:
    """Run every trial of a config with a challenge policy, as the engine and aic_model would, and score it."""
    from insertkit.aic.bridge import BridgeOptions
    from insertkit.aic.run import AicFactory, check_policy
    from insertkit.aic.scoring_yaml import scoring_yaml
    from insertkit.atomic import atomic_write_json, atomic_write_text
    from insertkit.episodes.runner import RunOptions
    from insertkit.episodes.staged_batch import StagedResult, run_staged_batch
    from insertkit.episodes.summary import stage_table, summarize, summary_table
    from insertkit.sim.world import WorldOptions
    from insertkit.tools.threads import share_threads
    from insertkit.tools.trials import episode_trials

    if not (math.isfinite(camera_scale) and 0.05 <= camera_scale <= 1.0):
        raise UsageError(f"--camera-scale {camera_scale}: use a value in [0.05, 1.0]")
    if time_limit is not None and not (math.isfinite(time_limit) and time_limit > 0):
        raise UsageError(f"--time-limit {time_limit}: use a finite time > 0 s")
    if clock_at_goal is not None and not (math.isfinite(clock_at_goal) and clock_at_goal >= 0):
        raise UsageError(f"--clock-at-goal {clock_at_goal}: use a finite time >= 0 s")
    if workers < 1:
        raise UsageError(f"--workers {workers}: need at least 1")
    folders = tuple(str(p.resolve()) for p in path or ())
    for p in path or ():
        if not p.is_dir():
            raise UsageError(f"--path {p}: no such folder; pass the folder that holds the policy's package")
    check_policy(policy, folders)  # a bad name or an unsupported import: one line, before any trial
    trial_list = episode_trials(config, trials, seed, plug)
    if time_limit is not None:
        over = [t.name for t in trial_list if time_limit > t.task.time_limit]
        if over:
            raise UsageError(
                f"--time-limit {time_limit:g}: more than the task's own limit in {', '.join(over)}"
            )
    out.mkdir(parents=True, exist_ok=True)
    share_threads(workers)
    options = BridgeOptions(ground_truth, charge_wall_time, time_limit, echo_log, clock_at_goal)
    factory = AicFactory(policy, options, folders)
    run_options = RunOptions(grasp_noise=grasp_noise, world=WorldOptions(camera_scale=camera_scale))

    def tick(res: StagedResult) -> None:
        rec = res.record
        kind = rec.score["tier3_kind"] if rec.score else rec.status
        console.print(f"  {rec.trial:>10}  {rec.target:<32} {kind:<11} total {rec.total:6.2f}")

    results = run_staged_batch(trial_list, factory, seed, workers, run_options, tick)
    records = [r.record for r in results]
    logs = out / "logs"
    logs.mkdir(exist_ok=True)
    for r in results:
        lines = r.diagnostics.get("log", [])
        text = "".join(f"[{level.upper()}] [{t:.3f}] {msg}\n" for t, level, msg in lines)
        atomic_write_text(logs / f"{Path(r.record.trial).name}.log", text)
    atomic_write_text(out / "scoring.yaml", scoring_yaml(records))
    summary = summarize(records)
    doc = {
        "policy": policy,
        "seed": seed,
        "bridge": options.__dict__ | {"camera_scale": camera_scale, "path": list(folders)},
        "command": "insertkit " + " ".join(sys.argv[1:]),
        "privileged": summary["all"]["privileged"],
        "summary": summary,
        "records": [
            {**r.record.to_json(), "aic": {k: v for k, v in r.diagnostics.items() if k != "log"}}
            for r in results
        ],
    }
    atomic_write_json(out / "results.json", doc)
    tables = table_console(console)
    title = f"aic policy {policy}" + (" (ground truth)" if ground_truth else "")
    tables.print(summary_table(summary, title))
    tables.print(stage_table(summary))
    console.print(f"total {sum(r.total for r in records):.2f}; wrote {out}/scoring.yaml, results.json, logs/")
