"""`insertkit episode`: a batch of episodes of an episode policy or of the staged pipeline with a last-mile
policy, scored like the challenge, with a journal that resumes, a summary table and the `--json` document.
Registered on the root app by `tools/cli.py`."""

from __future__ import annotations

import math
import os
import sys
from pathlib import Path
from typing import Annotated, Any, cast

import typer

from insertkit.errors import InsertkitError, UsageError
from insertkit.tools.console import cli_console, table_console
from insertkit.tools.options import check_option_types, check_writable, parse_key_values
from insertkit.tools.threads import share_threads
from insertkit.tools.trials import check_file_names, check_trials_and_seed, episode_trials

console = cli_console()


def staged_options(
    handoff: float,
    estimator: str,
    plug_pose: str,
    port_noise_mm: float,
    port_noise_deg: float,
    time_cap: float,
    tracker_detector: str = "learned",
    retrack: bool = True,
    start: str = "nominal",
) -> dict:
    import numpy as np

    from insertkit.episodes import estimators
    from insertkit.episodes.starts import STARTS

    if start not in STARTS:
        raise UsageError(f"--start {start!r} is not known; use one of {', '.join(STARTS)}")

    if not np.isfinite(handoff) or not 0.0 <= handoff <= 0.1:
        raise UsageError(f"--handoff {handoff}: use a standoff in [0, 0.1] m (e.g. 0.04, 0.01 or 0)")
    ports, plugs = estimators.port_estimators(), estimators.plug_pose_estimators()
    if estimator not in ports:
        raise UsageError(f"--estimator {estimator!r} is not known; use one of {', '.join(sorted(ports))}")
    if plug_pose not in plugs:
        raise UsageError(f"--plug-pose {plug_pose!r} is not known; use one of {', '.join(sorted(plugs))}")
    for flag, value in (("--port-noise-mm", port_noise_mm), ("--port-noise-deg", port_noise_deg)):
        if not (math.isfinite(value) and value >= 0):
            raise UsageError(f"{flag} {value}: use a finite value >= 0")
    if not (math.isfinite(time_cap) and time_cap > 0):
        raise UsageError(f"--time-cap {time_cap}: use a finite time > 0 s")
    if tracker_detector not in ("learned", "oracle"):
        raise UsageError(f"--tracker-detector {tracker_detector!r} is not known; use learned or oracle")
    try:
        cls = ports[estimator].load(estimators.EstimatorUnavailableError)
    except estimators.EstimatorUnavailableError as e:
        raise UsageError(str(e)) from None
    values = {
        "port_noise_mm": port_noise_mm,
        "port_noise_deg": port_noise_deg,
        "tracker_detector": tracker_detector,
    }
    est_opts = estimators.cli_options(cast(type, cls), values)  # each estimator takes the values it reads
    out = {
        "handoff": handoff,
        "estimator": estimator,
        "plug_pose": plug_pose,
        "estimator_options": est_opts,
        "time_cap": time_cap,
    }
    if getattr(cls, "retracks", False) and not retrack:
        out.update(retrack=False, look_around=False)
    if start != "nominal":  # a nominal run's options (and so its journal's batch key) stay as they were
        out["start"] = start
    return out


# Options the staged pipeline alone reads (an episode policy such as the teacher ignores them), and those
# that only shape random trials (a --config's trials are the file's).
STAGED_ONLY: tuple[str, ...] = (
    "handoff",
    "estimator",
    "plug_pose",
    "port_noise_mm",
    "port_noise_deg",
    "tracker_detector",
)
STAGED_ONLY += ("time_cap", "retrack", "start")
RANDOM_ONLY = ("trials", "plug")


def _given(ctx: typer.Context, names: tuple[str, ...]) -> list[str]:
    """The options among `names` the user passed (not left at their defaults), as flags. Sources are
    compared by name: typer's click and the installed click each have their own `ParameterSource`."""
    sources = {n: getattr(ctx.get_parameter_source(n), "name", "DEFAULT") for n in names}
    return ["--" + n.replace("_", "-") for n in names if sources[n] not in ("DEFAULT", "DEFAULT_MAP")]


def episode(
    ctx: typer.Context,
    policy: Annotated[
        str,
        typer.Option(
            help="Episode policy (teacher) or last-mile policy (geometric, search, plug-ins) run in the "
            "staged pipeline; see `insertkit policies`."
        ),
    ] = "teacher",
    config: Annotated[
        str | None,
        typer.Option(help="Run these trials: a packaged config by name (aic_sample) or an AIC trial YAML."),
    ] = None,
    trials: Annotated[int, typer.Option(help="Number of random trials (without --config).")] = 3,
    seed: Annotated[
        int, typer.Option(help="Seed of the random trials and of trial i's noise (seed + i).")
    ] = 0,
    plug: Annotated[
        str, typer.Option(help="Random trials' plug type: sfp, sc, mixed, or balanced (alternating).")
    ] = "mixed",
    workers: Annotated[
        int,
        typer.Option(
            help="Parallel worker processes, spawned (results equal a serial run with the same threads "
            "per process)."
        ),
    ] = 1,
    handoff: Annotated[
        float, typer.Option(help="Staged: plug-tip standoff before the port mouth at the handoff, m.")
    ] = 0.04,
    estimator: Annotated[
        str,
        typer.Option(
            help="Staged: port estimator: tracker (deployable), or the privileged noisy (true port + "
            "noise) or truth."
        ),
    ] = "tracker",
    plug_pose: Annotated[
        str,
        typer.Option(
            help="Staged: plug-in-hand estimate: vision or nominal (deployable), or the privileged truth."
        ),
    ] = "vision",
    port_noise_mm: Annotated[
        float, typer.Option(help="Staged, --estimator noisy: port position noise per axis, mm.")
    ] = 0.1,
    port_noise_deg: Annotated[
        float, typer.Option(help="Staged, --estimator noisy: port rotation noise per axis, deg.")
    ] = 0.1,
    tracker_detector: Annotated[
        str,
        typer.Option(
            help="Staged, --estimator tracker: learned (trained keypoints) or oracle (true keypoints + "
            "pixel noise; a privileged diagnostic)."
        ),
    ] = "learned",
    time_cap: Annotated[float, typer.Option(help="Staged: seconds the last-mile policy has.")] = 30.0,
    retrack: Annotated[
        bool,
        typer.Option(
            "--retrack/--no-retrack",
            help="Staged, --estimator tracker: look around when the target is not in view and re-track "
            "the port at a hover pose before the handoff (default on).",
        ),
    ] = True,
    start: Annotated[
        str,
        typer.Option(
            help="Staged: where the last mile starts: nominal (the handoff), s1 (tip pressed on the port "
            "face 1-3 mm off the axis) or s2 (plug 3-6 deg misoriented in the grasp, unknown to the "
            "in-hand estimate); docs/episode.md."
        ),
    ] = "nominal",
    policy_path: Annotated[
        Path | None,
        typer.Option(help="Staged, learned policies: the deploy folder `insertkit train` exported."),
    ] = None,
    lastmile_option: Annotated[
        list[str] | None,
        typer.Option(
            help="Staged: KEY=VALUE for the last-mile policy's constructor, repeatable (e.g. follow_gain=0)."
        ),
    ] = None,
    json_path: Annotated[
        Path | None, typer.Option("--json", help="Write per-trial records and the summary.")
    ] = None,
    arrays: Annotated[Path | None, typer.Option(help="Folder for per-trial .npz arrays (TCP, F/T).")] = None,
    report: Annotated[
        Path | None, typer.Option(help="Folder for plots (score distribution, final tip offsets).")
    ] = None,
    grasp_noise: Annotated[
        bool,
        typer.Option("--grasp-noise/--no-grasp-noise", help="Eval-style grasp noise (~2 mm, 0.04 rad)."),
    ] = True,
    resume: Annotated[
        bool,
        typer.Option(
            help="Continue the interrupted batch of the same command from its journal beside --json "
            "(r.json -> r.jsonl): finished trials are not run again."
        ),
    ] = False,
    inject: Annotated[
        list[str] | None,
        typer.Option(
            help="Fault injection, repeatable: KIND@SECONDS[:ARG] of episode time: ft_nan@2, ft_inf@2 "
            "(every F/T reading from then on), ft_spike@2[:NEWTONS], camera_drop@2[:CAMERA], "
            "tracking_loss@2[:SECONDS]; each trial records each fault's outcome (docs/episode.md)."
        ),
    ] = None,
    trial_timeout: Annotated[
        float | None,
        typer.Option(
            help="Wall-clock seconds a trial may take: each trial runs in a spawned worker process, killed "
            "at the deadline; that trial is recorded as aborted (trial timeout), the batch goes on.",
            show_default=False,
        ),
    ] = None,
) -> None:
    """Run scored insertion episodes on the embedded workcell and print a summary table."""
    import shlex

    import numpy as np
    from tqdm import tqdm

    from insertkit.atomic import atomic_write, atomic_write_json
    from insertkit.episodes.faults import parse_fault
    from insertkit.episodes.interrupt import Interrupted, interruptible
    from insertkit.episodes.journal import batch_key, journal_entry, open_batch_journal
    from insertkit.episodes.policies import factory, kind
    from insertkit.episodes.runner import RunOptions
    from insertkit.episodes.staged_batch import StagedResult, run_staged_batch
    from insertkit.episodes.summary import stage_table, summarize, summary_table

    if not 1 <= workers <= max(64, os.cpu_count() or 1):
        raise UsageError(f"--workers {workers}: use 1 to {max(64, os.cpu_count() or 1)} processes")
    if seed < 0:  # with --config too: trial i's noise is seeded seed + i
        raise UsageError(f"--seed {seed}: use a seed >= 0")
    if resume and json_path is None:
        raise UsageError("--resume needs --json PATH: the batch's journal is beside it (r.json -> r.jsonl)")
    faults = tuple(parse_fault(f) for f in inject or ())
    if trial_timeout is not None and not (math.isfinite(trial_timeout) and trial_timeout > 0):
        raise UsageError(f"--trial-timeout {trial_timeout}: use a finite time > 0 s of wall time")
    share_threads(workers)
    staged = kind(policy) == "lastmile"
    ignored = _given(ctx, STAGED_ONLY) if not staged else []
    if ignored:
        raise UsageError(
            f"{ignored[0]} applies to last-mile policies run staged; {policy!r} is an episode policy "
            f"(drop {', '.join(ignored)})"
        )
    ignored = _given(ctx, RANDOM_ONLY) if config is not None else []
    if ignored:
        raise UsageError(
            f"{ignored[0]} shapes random trials; --config {config} runs the file's trials "
            f"(drop {', '.join(ignored)})"
        )
    options = (
        staged_options(
            handoff,
            estimator,
            plug_pose,
            port_noise_mm,
            port_noise_deg,
            time_cap,
            tracker_detector,
            retrack,
            start,
        )
        if staged
        else {}
    )
    if policy_path is not None:
        if not staged:
            raise UsageError(f"--policy-path applies to last-mile policies; {policy!r} is an episode policy")
        if not policy_path.is_dir():
            raise UsageError(
                f"--policy-path {policy_path}: no such folder; pass the deploy/ of a training run"
            )
        options["lastmile_options"] = {"path": str(policy_path)}
    if lastmile_option:
        if not staged:
            raise UsageError(
                f"--lastmile-option applies to last-mile policies; {policy!r} is an episode policy"
            )
        options.setdefault("lastmile_options", {}).update(
            parse_key_values(lastmile_option, "--lastmile-option")
        )
    if staged:
        from insertkit.lastmile import registry

        try:  # a missing artifact or an unknown option fails here, not in every trial
            made = registry.create(policy, **options.get("lastmile_options", {}))
        except InsertkitError:
            raise
        except TypeError as e:
            raise UsageError(f"--lastmile-option: {e}") from None
        except Exception as e:  # a plugin raising in __init__, a garbage policy.json, an empty actor.pt
            where = f" from --policy-path {policy_path}" if policy_path is not None else ""
            raise UsageError(
                f"--policy {policy}: the plugin cannot be built{where}: {type(e).__name__}: {e}"
            ) from None
        if lastmile_option:  # a wrong-typed value would otherwise fail in every trial, not here
            check_option_types(
                made, parse_key_values(lastmile_option, "--lastmile-option"), "--lastmile-option"
            )
    make_policy = factory(policy, **options)
    engine = None
    if staged:
        from insertkit.episodes.estimators import port_estimator

        # Fails here, saying why, if not ready; and says which precision a detector runs in.
        built = port_estimator(estimator, **options["estimator_options"])
        engine = built.engine() if hasattr(built, "engine") else None
        if engine is not None:
            console.print(f"detector: {engine['precision']} on {engine['cpu']} ({engine['reason']})")
    if config is None:
        check_trials_and_seed(trials, seed)
    for flag, path, folder in (
        ("--json", json_path, False),
        ("--arrays", arrays, True),
        ("--report", report, True),
    ):
        if path is not None:  # before the trials are made and run, not after
            check_writable(path, flag, folder)
    trial_list = episode_trials(config, trials, seed, plug)
    if arrays is not None:
        check_file_names(trial_list, "--arrays")
    done: dict[int, Any]
    journal, done = None, {}
    if json_path is not None:
        batch = batch_key(policy, seed, options, grasp_noise, faults, trial_list, trial_timeout)
        journal, done = open_batch_journal(json_path, batch, resume, arrays)
    bar = tqdm(total=len(trial_list), initial=len(done), desc="episodes", unit="trial", disable=None)

    def tick(res: StagedResult):
        rec = res.record
        if arrays is not None:  # before the journal line: a journalled trial has its arrays
            atomic_write(
                arrays / f"{rec.trial}.npz",
                lambda f: np.savez_compressed(f, **cast(dict[str, Any], rec.arrays)),
            )
        if journal is not None:
            journal.append(journal_entry(res, rec.seed - seed))
        bar.update(1)
        bar.set_postfix_str(f"{rec.trial}: {rec.score['tier3_kind'] if rec.score else rec.status}")

    run_options = RunOptions(grasp_noise=grasp_noise, faults=faults)
    try:
        with interruptible():
            results = run_staged_batch(
                trial_list, make_policy, seed, workers, run_options, tick, done, trial_timeout
            )
    except Interrupted as stop:
        bar.close()
        if json_path is not None:
            doc = _episode_doc(policy, seed, staged, options, engine, stop.results)
            atomic_write_json(json_path, {**doc, "interrupted": True})
        where = f"; kept in {journal.path}, rerun with --resume to finish" if journal is not None else ""
        print(
            f"insertkit: interrupted ({stop.signal_name}): {len(stop.results)} of {len(trial_list)} "
            f"trials finished{where}",
            file=sys.stderr,
        )
        raise SystemExit(stop.exit_code) from None
    finally:
        if journal is not None:
            journal.close()
    bar.close()
    records = [r.record for r in results]
    summary = summarize(records)
    title = f"policy {policy}" + (
        f" (staged: estimator {estimator}, plug pose {plug_pose}, handoff {handoff * 1e3:g} mm"
        + (f", start {start})" if start != "nominal" else ")")
        if staged
        else ""
    )
    # Piped output (a log file) gets a width that fits the table instead of rich's 80 columns.
    tables = table_console(console)
    tables.print(summary_table(summary, title))
    tables.print(stage_table(summary))
    for rec in records:
        kind_ = rec.score["tier3_kind"] if rec.score else rec.status
        total = f"{rec.total:6.2f}" if rec.score else "  void"
        console.print(f"  {rec.trial:>10}  {rec.target:<32} {kind_:<10} total {total}")
    command = "insertkit " + " ".join(shlex.quote(a) for a in sys.argv[1:]) if sys.argv[1:] else None
    if report is not None:
        from insertkit.episodes.report import write_report

        write_report(records, report, title, [r.diagnostics for r in results], command)
        console.print(f"wrote {report}/")
    if json_path is not None:
        atomic_write_json(json_path, _episode_doc(policy, seed, staged, options, engine, results, summary))
        console.print(f"wrote {json_path}")


def _episode_doc(
    policy: str,
    seed: int,
    staged: bool,
    options: dict,
    engine: dict | None,
    results: list,
    summary: dict | None = None,
) -> dict:
    """The `--json` document of a batch's results (all of them, or those finished when interrupted);
    ``summary`` is theirs when the caller has it already."""
    from insertkit.episodes.summary import summarize

    records = [r.record for r in results]
    summary = summarize(records) if summary is None else summary
    doc = {"policy": policy, "seed": seed, "privileged": summary["all"]["privileged"], "summary": summary}
    if staged:
        from insertkit.episodes.report import handoff_stats

        doc["pipeline"] = {"lastmile": policy, **options}
        doc["detector_engine"] = engine
        doc["handoff_stats"] = handoff_stats(records, [r.diagnostics for r in results])
    doc["records"] = [r.to_json() if staged else r.record.to_json() for r in results]
    return doc
