"""`insertkit track ...`: tracker diagnostics on a validation set, and the keypoint network's training."""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path
from typing import Annotated, Any, cast

import typer
from rich.table import Table

from insertkit.errors import UsageError
from insertkit.tools.console import cli_console

app = typer.Typer(no_args_is_help=True, help="The tracker: diagnostics and the keypoint network.")
console = cli_console()

DEFAULT_DATA = Path("runs/keypoints/data")
DEFAULT_RUN = Path("runs/keypoints/run")


@app.command()
def diagnose(
    set_path: Annotated[
        str,
        typer.Option(
            "--set",
            help="Packaged validation set by name (`insertkit datasets`) or a folder holding set.yaml.",
        ),
    ] = "standoff_2cm",
    n: Annotated[int | None, typer.Option(help="Configurations (default: the set's n).")] = None,
    seed: Annotated[int | None, typer.Option(help="Seed of the configurations (default: the set's).")] = None,
    detector: Annotated[
        str, typer.Option(help="learned (images) or oracle (projected CAD + noise).")
    ] = "learned",
    json_path: Annotated[
        Path | None, typer.Option("--json", help="Write per-configuration poses and the summary.")
    ] = None,
    plots: Annotated[
        Path | None, typer.Option(help="Folder for error histograms and a keypoint overlay.")
    ] = None,
    frames: Annotated[
        int | None, typer.Option(help="Tracker updates per configuration (default: the set's).")
    ] = None,
    weights: Annotated[
        Path | None, typer.Option(help="Detector weights folder or checkpoint (default: tracker/weights).")
    ] = None,
    calibration: Annotated[
        Path | None, typer.Option(help="Calibration YAML (default: the workcell's true rig).")
    ] = None,
    drop_camera: Annotated[
        str | None, typer.Option(help="Withhold this camera's images (robustness check).")
    ] = None,
    outliers: Annotated[
        float | None, typer.Option(help="Oracle: fraction of gross outliers among keypoints.")
    ] = None,
    outlier_px: Annotated[
        tuple[float, float] | None,
        typer.Option(help="Oracle: outlier displacement range in px (default 8 80)."),
    ] = None,
    sigma_px: Annotated[float | None, typer.Option(help="Oracle: pixel noise (default: the set's).")] = None,
    robust: Annotated[str, typer.Option(help="Robust loss: huber, cauchy, tukey or none.")] = "huber",
    icp: Annotated[
        bool,
        typer.Option(
            "--icp", help="Also refine each estimate by depth ICP (tracker/icp.py) and compare the two."
        ),
    ] = False,
    depth_noise_mm: Annotated[
        float | None,
        typer.Option(help="With --icp: Gaussian noise per depth pixel, in mm (default: the set's, 0)."),
    ] = None,
    precision: Annotated[
        str,
        typer.Option(
            help="Learned detector: auto (bfloat16 where the CPU runs it natively, else int8 on x86, else "
            "float32), float32, bfloat16 or int8."
        ),
    ] = "auto",
) -> None:
    """Place the plug at the set's standoff from each target port, track, and report the errors."""
    from dataclasses import asdict, replace

    from tqdm import tqdm

    from insertkit.atomic import atomic_write_json
    from insertkit.resources import resolve_set
    from insertkit.tracker.calibration import tracker_cameras
    from insertkit.tracker.config import TrackerConfig
    from insertkit.tracker.diagnose import (
        comparison_rows,
        icp_summary,
        save_histograms,
        save_overlay,
        summarize,
        summary_rows,
    )
    from insertkit.tracker.icp import IcpConfig
    from insertkit.tracker.synth.diagnose import run_set
    from insertkit.tracker.validation import load_set

    if detector not in ("learned", "oracle"):
        raise UsageError(f"--detector {detector!r}: use learned or oracle")
    if robust not in ("huber", "cauchy", "tukey", "none"):
        raise UsageError(f"--robust {robust!r}: use huber, cauchy, tukey or none")
    if depth_noise_mm is not None and not (icp and depth_noise_mm >= 0):
        raise UsageError(f"--depth-noise-mm {depth_noise_mm}: use a sigma >= 0 together with --icp")
    vset = load_set(resolve_set(set_path)).with_(
        n=n,
        seed=seed,
        frames=frames,
        depth_noise_sigma_m=None if depth_noise_mm is None else depth_noise_mm * 1e-3,
    )
    if vset.n < 1 or vset.frames < 1:
        raise UsageError("--n and --frames must be >= 1")
    if outliers is not None or sigma_px is not None or outlier_px is not None:
        if not 0.0 <= (outliers or 0.0) < 1.0:
            raise UsageError(f"--outliers {outliers}: use a fraction in [0, 1)")
        if sigma_px is not None and not (math.isfinite(sigma_px) and sigma_px > 0):
            raise UsageError(f"--sigma-px {sigma_px}: use a finite pixel noise > 0")
        if outlier_px is not None and not (
            all(math.isfinite(v) for v in outlier_px) and 0 <= outlier_px[0] <= outlier_px[1]
        ):
            lo, hi = outlier_px
            raise UsageError(f"--outlier-px {lo:g} {hi:g}: use MIN MAX with 0 <= MIN <= MAX (e.g. 8 80)")
        vset = replace(
            vset,
            oracle=replace(
                vset.oracle,
                outlier_fraction=vset.oracle.outlier_fraction if outliers is None else outliers,
                sigma_px=vset.oracle.sigma_px if sigma_px is None else sigma_px,
                outlier_px=vset.oracle.outlier_px
                if outlier_px is None
                else cast(tuple[float, float], tuple(outlier_px)),
            ),
        )
    from insertkit.calib.camera import nominal_rig

    size = (nominal_rig(vset.camera_scale)["center"].width, nominal_rig(vset.camera_scale)["center"].height)
    cameras = tracker_cameras(calibration, expect_size=size, scale=vset.camera_scale)
    if drop_camera is not None and drop_camera not in cameras:
        raise UsageError(f"--drop-camera {drop_camera!r}: use one of {sorted(cameras)}")
    learned = None
    if detector == "learned":
        from insertkit.tracker.engine import PRECISIONS
        from insertkit.tracker.learned import LearnedConfig, LearnedDetector

        if precision not in PRECISIONS:
            raise UsageError(f"--precision {precision!r}: use one of {', '.join(PRECISIONS)}")
        learned = LearnedDetector(cameras, weights, LearnedConfig(precision=precision))
        eng = learned.engine
        console.print(f"detector: {eng.precision} on {eng.describe()['cpu']} ({eng.reason})")
    config = TrackerConfig(robust=robust)
    bar = tqdm(total=vset.n, desc=f"diagnose ({detector})", unit="config", disable=None)

    def tick(i: int, rec: dict[str, Any]):
        bar.update(1)
        if rec["pos_err_mm"] is not None:
            bar.set_postfix_str(f"{rec['pos_err_mm']:.3f} mm {rec['yaw_err_deg']:.3f} deg")

    records, overlay = run_set(
        vset, cameras, detector, config, learned, drop_camera, tick, IcpConfig() if icp else None
    )
    bar.close()
    summary = summarize(records)
    refined = icp_summary(records) if icp else None
    noise = f", depth noise {vset.depth_noise_sigma_m * 1e3:g} mm" if icp and vset.depth_noise_sigma_m else ""
    table = Table(title=f"{vset.name}: {detector} detector, {vset.n} configurations, seed {vset.seed}{noise}")
    table.add_column("quantity")
    if refined is None:
        table.add_column("median", justify="right")
        table.add_column("p90", justify="right")
        rows: Sequence[tuple[str, ...]] = summary_rows(summary)
    else:
        for col in ("tracker median", "tracker p90", "+ ICP median", "+ ICP p90"):
            table.add_column(col, justify="right")
        rows = comparison_rows(summary, refined)
    for row in rows:
        table.add_row(*row)
    console.print(table)
    console.print(
        f"wrong-port picks: {summary['wrong_port']}   missing targets: {summary['missing']}   "
        f"degraded updates: {summary['degraded_updates']}"
    )
    if refined is not None:
        status = ", ".join(f"{k} {v}" for k, v in sorted(refined["status"].items()))
        console.print(f"ICP: {status or 'not run'}   wrong-port picks after ICP: {refined['wrong_port']}")
    if json_path is not None:
        atomic_write_json(
            json_path,
            {
                "set": vset.name,
                "set_source": vset.source,
                "seed": vset.seed,
                "n": vset.n,
                "frames": vset.frames,
                "detector": detector,
                "detector_engine": learned.engine.describe() if learned is not None else None,
                "torch_threads": _torch_threads() if learned is not None else None,
                "drop_camera": drop_camera,
                "oracle": vars(vset.oracle) if detector == "oracle" else None,
                "robust": robust,
                "icp": asdict(IcpConfig()) if icp else None,
                "depth_noise_sigma_m": vset.depth_noise_sigma_m if icp else None,
                "summary": summary,
                "summary_icp": refined,
                "configs": records,
            },
        )
        console.print(f"wrote {json_path}")
    if plots is not None:
        title = f"{vset.name}, {detector} detector, n={vset.n}, seed {vset.seed}"
        save_histograms(records, plots / "errors.png", title)
        if icp:
            save_histograms([r["icp"] for r in records], plots / "errors_icp.png", f"{title}, + depth ICP")
        if overlay is not None:
            save_overlay(
                overlay.image,
                overlay.detected,
                overlay.true,
                plots / "overlay.png",
                overlay.title,
                overlay.crop,
            )
        extra = (", errors_icp.png" if icp else "") + (", overlay.png" if overlay is not None else "")
        console.print(f"wrote {plots}/errors.png{extra}")


@app.command("train-keypoints")
def train_keypoints(
    data: Annotated[Path, typer.Option(help="Folder of rendered shards (made if missing).")] = DEFAULT_DATA,
    run: Annotated[Path, typer.Option(help="Run folder: checkpoints, log.jsonl, TensorBoard.")] = DEFAULT_RUN,
    shards: Annotated[
        int, typer.Option(help="Shards to render (10 random trials each) before training.")
    ] = 60,
    steps: Annotated[
        int, typer.Option(help="Optimizer steps in total (a resumed run continues to this).")
    ] = 2500,
    batch: Annotated[int, typer.Option(help="Crops per step.")] = 12,
    lr: Annotated[float, typer.Option(help="Peak learning rate (AdamW, cosine decay).")] = 2e-3,
    minutes: Annotated[float | None, typer.Option(help="Stop (with a checkpoint) after this long.")] = None,
    resume: Annotated[bool, typer.Option(help="Continue from RUN/last.pt if it exists.")] = True,
    export: Annotated[
        bool, typer.Option(help="Write tracker/weights (int8 trunk + head) at the end.")
    ] = False,
    seed: Annotated[int, typer.Option(help="Seed of the rendered trials and of training.")] = 0,
    threads: Annotated[
        int, typer.Option(help="Torch intra-op threads (1 is faster on a shared machine).")
    ] = 1,
) -> None:
    """Render training crops (resumable), train the ResNet18-GN keypoint network, optionally export it."""
    from tqdm import tqdm

    from insertkit.tracker.train import TrainConfig, train

    if shards < 3 or steps < 1 or batch < 1:
        raise UsageError("--shards must be >= 3 and --steps, --batch >= 1")
    from insertkit.tracker.synth.dataset import generate

    have = len(list(data.glob("shard_*.npz"))) if data.exists() else 0
    if have < shards:
        gbar = tqdm(total=shards, initial=have, desc="render shards", unit="shard", disable=None)
        generate(data, shards, seed, progress=lambda k, n: gbar.update(max(0, k - gbar.n)))
        gbar.close()
    cfg = TrainConfig(steps=steps, batch=batch, lr=lr, seed=seed, threads=threads)
    start = 0
    if resume and (run / "last.pt").exists():
        import torch

        start = int(torch.load(run / "last.pt", map_location="cpu", weights_only=False)["step"])
        console.print(f"resuming {run}/last.pt at step {start}")
    bar = tqdm(total=steps, initial=start, desc="train", unit="step", disable=None)

    def tick(step: int, m: dict[str, float]):
        bar.update(step - bar.n)
        post = f"loss {m['loss']:.3f} off {m['offset']:.3f}"
        if "val_err_median_px" in m:
            post += f" | val {m['val_err_median_px']:.3f}px rec {m['val_recall']:.2f}"
        bar.set_postfix_str(post)

    last = train(data, run, cfg, resume=resume, progress=tick, max_minutes=minutes)
    bar.close()
    console.print(f"checkpoint {last}")
    if export:
        from insertkit.tracker.learned import export_weights

        trunk, head = export_weights(last)
        console.print(f"wrote {trunk} and {head}")


@app.command("export-keypoints")
def export_keypoints(
    checkpoint: Annotated[Path, typer.Option(help="Training checkpoint (RUN/last.pt).")] = DEFAULT_RUN
    / "last.pt",
    out: Annotated[Path | None, typer.Option(help="Folder (default: tracker/weights).")] = None,
) -> None:
    """Write the int8 trunk and head files the detector and the RL policy load."""
    from insertkit.tracker.learned import WEIGHTS_DIR, export_weights

    if not checkpoint.is_file():
        raise UsageError(
            f"--checkpoint {checkpoint}: no such file; train with `insertkit track train-keypoints`"
        )
    trunk, head = export_weights(checkpoint, out or WEIGHTS_DIR)
    console.print(f"wrote {trunk} and {head}")


def _torch_threads() -> int:
    import torch

    return torch.get_num_threads()
