"""`insertkit calibrate ...`: capture (simulated), run, check. Thin verbs over insertkit.calib."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from insertkit.errors import UsageError
from insertkit.tools.console import cli_console
from insertkit.tools.options import check_writable

app = typer.Typer(
    no_args_is_help=True,
    help="Camera calibration: intrinsics and tool_T_cam (wrist) or base_T_cam (static) with uncertainty.",
)
console = cli_console()


def _cameras(value: str | None) -> tuple[str, ...] | None:
    return tuple(c.strip() for c in value.split(",") if c.strip()) if value else None


@app.command("capture")
def capture(
    out: Annotated[Path, typer.Option(help="Capture-set folder to create.")],
    sim: Annotated[
        bool, typer.Option("--sim", help="Capture in the simulated workcell (the only source built in).")
    ] = False,
    seed: Annotated[
        int, typer.Option(help="Seed of the robot poses (and of the cell unless --cell-seed).")
    ] = 0,
    cell_seed: Annotated[
        int | None, typer.Option(help="Seed of the cell: trial, board placement, camera mount errors.")
    ] = None,
    views: Annotated[int, typer.Option(help="Number of captures (robot poses).")] = 30,
    scale: Annotated[
        float, typer.Option(help="Camera resolution scale (1.0 = the cameras' full 1152 x 1024).")
    ] = 1.0,
    nominal_mounts: Annotated[
        bool, typer.Option(help="Cameras exactly at the nominal rig (no mount errors).")
    ] = False,
    overwrite: Annotated[bool, typer.Option(help="Replace --out if it exists.")] = False,
    json_path: Annotated[Path | None, typer.Option("--json", help="Write a JSON summary.")] = None,
) -> None:
    """Make a capture set: ChArUco board fixed in the cell, robot through planned diverse poses."""
    from tqdm import tqdm

    from insertkit.atomic import atomic_write_json
    from insertkit.calib.synth.capture import SimCaptureOptions, capture_sim

    if not sim:
        raise UsageError(
            "capture needs --sim (a real cell writes the same folder format itself: see docs/calibrate.md)"
        )
    if views < 3:
        raise UsageError(f"--views {views}: need at least 3 captures")
    if not 0.1 <= scale <= 1.0:
        raise UsageError(f"--scale {scale}: use a value in [0.1, 1.0]")
    check_writable(out, "--out", folder=True)  # before the captures, not after them
    if json_path is not None:
        check_writable(json_path, "--json")
    bar = tqdm(total=views, desc="capture", unit="view", disable=None)
    res = capture_sim(
        out,
        seed,
        SimCaptureOptions(n_views=views, scale=scale, mount_error=not nominal_mounts, cell_seed=cell_seed),
        overwrite,
        bar.update,
    )
    bar.close()
    console.print(f"wrote {res.n_views} captures x 3 cameras to {out} (truth in {out}/truth.yaml)")
    if json_path is not None:
        atomic_write_json(
            json_path, {"out": str(out), "seed": seed, "views": res.n_views, "trial": res.trial}
        )


@app.command("run")
def run(
    capture_dir: Annotated[Path, typer.Argument(help="Capture-set folder (docs/calibrate.md).")],
    out: Annotated[Path, typer.Option(help="Calibration YAML to write.")] = Path("cell.yaml"),
    cameras: Annotated[
        str | None, typer.Option(help="Comma-separated cameras (default: all in the set).")
    ] = None,
    min_views: Annotated[int, typer.Option(help="Fewest usable views per camera.")] = 8,
    min_corners: Annotated[int, typer.Option(help="Fewest detected corners for a view to count.")] = 12,
    report: Annotated[
        bool, typer.Option(help="Write <out>.report.txt/.json and residual maps beside --out.")
    ] = True,
    json_path: Annotated[
        Path | None, typer.Option("--json", help="Write the report's JSON here too.")
    ] = None,
    intrinsics: Annotated[
        list[str] | None,
        typer.Option(
            help="Known intrinsics: FILE (every camera) or CAMERA=FILE, repeatable; an insertkit "
            "calibration, OpenCV FileStorage YAML or ROS camera_info YAML."
        ),
    ] = None,
    intrinsics_mode: Annotated[
        str, typer.Option(help="fixed: held; prior: estimated with a prior at the file's values.")
    ] = "fixed",
    intrinsics_sigma_px: Annotated[
        float | None, typer.Option(help="Prior 1-sigma of fx, fy, cx, cy (px); else the file's own.")
    ] = None,
    intrinsics_sigma_dist: Annotated[
        float | None, typer.Option(help="Prior 1-sigma of each distortion term; else the file's own.")
    ] = None,
    force: Annotated[bool, typer.Option(help="Write the calibration even when a sanity gate fails.")] = False,
    distortion: Annotated[
        str,
        typer.Option(
            help="Lens model of the estimated cameras: plumb_bob (k1 k2 p1 p2), k3, rational, or auto "
            "(per camera, the held-out reprojection winner)."
        ),
    ] = "plumb_bob",
    compare_distortion: Annotated[
        bool, typer.Option(help="Also judge plumb_bob, k3 and rational by held-out reprojection (report).")
    ] = False,
) -> None:
    """Calibrate every camera of a capture set: intrinsics, the mount pose, covariances, and a report.
    Exit code 1, nothing written, when a sanity gate fails (without --force)."""
    from tqdm import tqdm

    from insertkit.atomic import atomic_write_json
    from insertkit.calib.captureset import load_capture_set
    from insertkit.calib.gates import check_gates
    from insertkit.calib.io import save_calibration
    from insertkit.calib.pipeline import DISTORTION_CHOICES, run_calibration
    from insertkit.calib.report import build_report, report_text, write_report

    if min_views < 3:
        raise UsageError(f"--min-views {min_views}: need at least 3")
    if distortion not in DISTORTION_CHOICES:
        raise UsageError(f"--distortion {distortion!r}: use one of {', '.join(DISTORTION_CHOICES)}")
    check_writable(out, "--out")  # before the solve, and before any report is written beside it
    if json_path is not None:
        check_writable(json_path, "--json")
    cs = load_capture_set(capture_dir)
    cams = _cameras(cameras) or cs.cameras
    known = _known_intrinsics(
        intrinsics or [], cams, cs.image_sizes, intrinsics_mode, intrinsics_sigma_px, intrinsics_sigma_dist
    )
    bar = tqdm(total=len(cs.views) * len(cams), desc="detect", unit="image", disable=None)
    result = run_calibration(
        cs, cams, min_views, min_corners, bar.update, known, distortion, compare_distortion
    )
    bar.close()
    rep = build_report(result)
    failed = check_gates(result)
    rep["gates"] = {"failed": [f.message for f in failed], "forced": bool(force and failed)}
    if failed and not force:
        print(report_text(rep), end="")
        for f in failed:
            typer.echo(f"refused: {f.message}", err=True)
        typer.echo(f"nothing written; fix the capture set or pass --force to write {out} anyway", err=True)
        raise SystemExit(1)
    # everything is computed before anything is written; each file is written atomically
    stem = out.with_suffix("") if out.suffix in (".yaml", ".yml") else out
    written = write_report(result, rep, stem) if report else []
    save_calibration(out, result.calibration)
    if json_path is not None:
        atomic_write_json(json_path, rep)
    print(report_text(rep), end="")
    console.print(f"wrote {out}" + (f" and {len(written)} report files beside it" if written else ""))


def _known_intrinsics(
    specs: list[str],
    cams: tuple[str, ...],
    sizes: dict[str, tuple[int, int]],
    mode: str,
    sigma_px: float | None,
    sigma_dist: float | None,
):
    from insertkit.calib.known_intrinsics import load_intrinsics, with_mode

    by_cam: dict[str, Path] = {}
    for spec in specs:
        cam, sep, file = spec.partition("=")
        if not sep:
            file, targets = spec, cams
        else:
            if cam not in cams:
                raise UsageError(
                    f"--intrinsics {spec}: camera {cam!r} is not calibrated here; cameras: {list(cams)}"
                )
            targets = (cam,)
        for c in targets:
            if c in by_cam:
                raise UsageError(f"--intrinsics: camera {c!r} is given twice")
            by_cam[c] = Path(file)
    return {
        c: with_mode(load_intrinsics(p, c), mode, sizes[c], c, sigma_px, sigma_dist)
        for c, p in by_cam.items()
    }


@app.command("import")
def import_(
    target: Annotated[Path, typer.Option(help="YAML of the target (as capture.yaml's target:).")],
    out: Annotated[Path, typer.Option(help="Capture-set folder to create.")],
    images: Annotated[
        Path | None, typer.Argument(help="Folder of one camera's images (png, jpg, ...); or use --bag.")
    ] = None,
    poses: Annotated[
        Path | None,
        typer.Option(help="Pose file (CSV/text id v1 v2 ..., YAML/JSON) or folder of <id>.yaml."),
    ] = None,
    convention: Annotated[
        str | None,
        typer.Option(help="xyz_quat_wxyz, xyz_quat_xyzw, ur_rotvec or matrix4x4 (never guessed)."),
    ] = None,
    bag: Annotated[
        Path | None, typer.Option(help="A ROS bag (ROS 1 .bag or ROS 2 folder) instead of IMAGES + --poses.")
    ] = None,
    image_topic: Annotated[
        str | None, typer.Option(help="With --bag: the sensor_msgs Image or CompressedImage topic.")
    ] = None,
    pose_topic: Annotated[
        str | None, typer.Option(help="With --bag: a PoseStamped / TransformStamped topic of base_T_tcp.")
    ] = None,
    tf: Annotated[
        tuple[str, str] | None,
        typer.Option(help="With --bag: base_T_tcp from /tf, as FRAME_A FRAME_B (parent, child)."),
    ] = None,
    max_dt: Annotated[
        float, typer.Option(help="With --bag: most seconds between an image's stamp and its pose's.")
    ] = 0.02,
    camera: Annotated[str, typer.Option(help="Camera name in the capture set.")] = "camera",
    setup: Annotated[
        str, typer.Option(help="eye_in_hand (wrist camera) or eye_to_hand (static).")
    ] = "eye_in_hand",
    translation_unit: Annotated[str, typer.Option(help="Unit of the poses' translations: m or mm.")] = "m",
    exclude: Annotated[
        list[str] | None, typer.Option(help="Glob of file names to leave out (repeatable).")
    ] = None,
    overwrite: Annotated[bool, typer.Option(help="Replace --out if it exists.")] = False,
    json_path: Annotated[Path | None, typer.Option("--json", help="Write a JSON summary.")] = None,
) -> None:
    """Make a capture set from an image folder and the robot's poses (base_T_tcp per image), or from a
    ROS bag's image topic and poses (--bag)."""
    import yaml

    from insertkit.atomic import atomic_write_json
    from insertkit.calib.errors import TargetDefinitionError
    from insertkit.calib.importer import import_capture_set
    from insertkit.calib.target import target_from_dict

    if bag is not None:
        given = [n for n, v in (("IMAGES", images), ("--poses", poses), ("--convention", convention)) if v]
        if given:
            raise UsageError(f"--bag reads images and poses from the bag; leave out {', '.join(given)}")
        if image_topic is None:
            raise UsageError("--bag needs --image-topic TOPIC")
        if (pose_topic is None) == (tf is None):
            raise UsageError("--bag needs exactly one of --pose-topic TOPIC or --tf FRAME_A FRAME_B")
    else:
        given = [
            n for n, v in (("--image-topic", image_topic), ("--pose-topic", pose_topic), ("--tf", tf)) if v
        ]
        if given:
            raise UsageError(f"{', '.join(given)} need(s) --bag")
        missing = [
            n for n, v in (("IMAGES", images), ("--poses", poses), ("--convention", convention)) if not v
        ]
        if missing:
            raise UsageError(f"import needs {', '.join(missing)} (or --bag FILE --image-topic T ...)")
    if not target.is_file():
        raise UsageError(f"--target {target}: no such file (a YAML like capture.yaml's target:)")
    try:
        t = target_from_dict(yaml.safe_load(target.read_text(encoding="utf-8")), f"--target {target}")
    except (yaml.YAMLError, UnicodeDecodeError):
        raise TargetDefinitionError(f"--target {target}: not valid YAML") from None
    if bag is not None:
        from insertkit.calib.rosbag import import_bag

        assert image_topic is not None  # checked above
        res = import_bag(bag, image_topic, t, out, pose_topic, tf, camera, setup, overwrite, max_dt)
    else:
        assert images is not None and poses is not None and convention is not None  # checked above
        res = import_capture_set(
            images,
            poses,
            convention,
            t,
            out,
            camera,
            setup,
            translation_unit,
            overwrite,
            tuple(exclude or ()),
        )
    w, h = res.image_size
    console.print(f"wrote {len(res.ids)} captures of camera {res.camera!r} ({w}x{h}, {setup}) to {out}")
    if json_path is not None:
        atomic_write_json(json_path, {"out": str(out), "camera": res.camera, "ids": list(res.ids)})


@app.command("check")
def check(
    calibration: Annotated[Path, typer.Argument(help="Calibration YAML from `calibrate run`.")],
    capture_dir: Annotated[Path, typer.Argument(help="A few new captures (same folder format).")],
    max_shift_mm: Annotated[float, typer.Option(help="Mount shift that counts as drift (mm).")] = 0.3,
    max_rot_deg: Annotated[float, typer.Option(help="Mount rotation that counts as drift (deg).")] = 0.1,
    rms_factor: Annotated[
        float, typer.Option(help="RMS above this times the calibrated RMS is drift.")
    ] = 2.0,
    json_path: Annotated[Path | None, typer.Option("--json", help="Write the check as JSON.")] = None,
) -> None:
    """Re-score a deployed calibration on new captures; exit code 1 when a camera drifted or could not
    be checked (no usable view of it, or the calibration lacks a captured camera)."""
    from insertkit.atomic import atomic_write_json
    from insertkit.calib.check import check_calibration, check_text
    from insertkit.calib.io import load_calibration

    try:
        cal = load_calibration(calibration)
    except UnicodeDecodeError:  # binary garbage: the loader reads text
        raise UsageError(
            f"{calibration}: not UTF-8 text; pass the calibration YAML `insertkit calibrate run` wrote"
        ) from None
    if json_path is not None:
        check_writable(json_path, "--json")
    res = check_calibration(
        cal, capture_dir, rms_factor=rms_factor, max_shift_mm=max_shift_mm, max_rot_deg=max_rot_deg
    )
    print(check_text(res), end="")
    if json_path is not None:
        atomic_write_json(json_path, res.to_json())
    if res.verdict != "ok":
        raise SystemExit(1)  # click would swallow typer.Exit under standalone_mode=False
