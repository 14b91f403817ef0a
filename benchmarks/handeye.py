"""Hand-eye accuracy: each OpenCV method against the joint GTSAM refinement, on the same detections.

    python benchmarks/handeye.py [--seeds 0 1 2] [--views 30] [--scale 1.0] [--capture DIR ...] [--json PATH]
    python benchmarks/handeye.py --eye-to-hand [--seeds 0 1 2] [--views 12]

`--eye-to-hand` benchmarks simulated eye-to-hand sets instead (a camera fixed on the enclosure floor, the
ChArUco plate on the tool, `calib/synth/eye_to_hand.py`): the pose compared is base_T_cam, and the
OpenCV methods get the robot poses inverted, as the pipeline gives them.

For each simulated capture set (render noise only; the cell's cameras carry seeded mount errors) it runs
`calib.pipeline.run_calibration` once: the seven OpenCV solvers (calibrateHandEye: Tsai, Park, Horaud,
Andreff, Daniilidis; calibrateRobotWorldHandEye: Shah, Li) get the per-camera OpenCV intrinsics and
board poses of exactly the corners the refinement uses. It prints each method's tool_T_cam error
against the workcell's ground truth (translation mm, rotation deg) and the refined result's, with the
ratio refined / best OpenCV method (best = lowest error for that camera and metric, chosen with the
truth: the most favourable peer). Ratios below 1 mean the refinement wins.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import time
from pathlib import Path

from insertkit.atomic import atomic_write_json
from insertkit.calib.handeye import ALL_METHODS, pose_error
from insertkit.calib.pipeline import run_calibration
from insertkit.calib.synth.capture import SimCaptureOptions, capture_sim
from insertkit.calib.synth.eye_to_hand import EyeToHandOptions, capture_eye_to_hand, load_eye_to_hand_truth
from insertkit.calib.synth.truth import compare, load_truth


def _truth(path: Path) -> dict:
    """Camera name -> true model; the pose slot is tool_T_cam, or base_T_cam for the static camera."""
    try:
        cam, _ = load_eye_to_hand_truth(path)
        return {cam.name: cam}
    except ValueError:
        return load_truth(path)[0]


def bench_set(path: Path) -> dict:
    t0 = time.perf_counter()
    run = run_calibration(path)
    solve_s = time.perf_counter() - t0
    truth = _truth(path)
    setups = {c: m.mount_pose_name for c, m in run.calibration.cameras.items()}
    out = {"capture": str(path), "solve_s": solve_s, "pose": setups, "cameras": {}}
    for cam, seeds in run.seeds.items():
        methods = {}
        for s in seeds:
            if s.tool_T_cam is None:
                methods[s.method] = None
                continue
            mm, deg = pose_error(s.tool_T_cam, truth[cam].tool_T_cam)
            methods[s.method] = {"mm": mm, "deg": deg}
        mm, deg = pose_error(run.calibration.cameras[cam].tool_T_cam, truth[cam].tool_T_cam)
        ok = [m for m in methods.values() if m]
        best_mm = min(m["mm"] for m in ok)
        best_deg = min(m["deg"] for m in ok)
        out["cameras"][cam] = {
            "opencv": methods,
            "refined": {"mm": mm, "deg": deg},
            "intrinsics_vs_truth": compare({cam: run.calibration.cameras[cam]}, truth)[cam],
            "best_opencv_mm": best_mm,
            "best_opencv_deg": best_deg,
            "ratio_mm": mm / best_mm,
            "ratio_deg": deg / best_deg,
        }
    return out


def print_set(res: dict) -> None:
    poses = ", ".join(f"{c}: {p}" for c, p in res["pose"].items())
    print(f"\n{res['capture']}  (calibration {res['solve_s']:.1f} s; pose compared: {poses})")
    cams = list(res["cameras"])
    print(f"{'method':<12}" + "".join(f"{c + ' mm':>12}{c + ' deg':>12}" for c in cams))
    for m in ALL_METHODS:
        row = f"{m:<12}"
        for c in cams:
            v = res["cameras"][c]["opencv"][m]
            row += f"{'failed':>24}" if v is None else f"{v['mm']:>12.4f}{v['deg']:>12.5f}"
        print(row)
    print(
        f"{'refined':<12}"
        + "".join(
            f"{res['cameras'][c]['refined']['mm']:>12.4f}{res['cameras'][c]['refined']['deg']:>12.5f}"
            for c in cams
        )
    )
    print(
        f"{'ratio':<12}"
        + "".join(
            f"{res['cameras'][c]['ratio_mm']:>12.3f}{res['cameras'][c]['ratio_deg']:>12.3f}" for c in cams
        )
    )


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    ap.add_argument("--views", type=int, default=None, help="captures per set (30; 12 with --eye-to-hand)")
    ap.add_argument("--eye-to-hand", action="store_true", help="static-camera sets, the plate on the tool")
    ap.add_argument("--scale", type=float, default=1.0)
    ap.add_argument("--capture", type=Path, nargs="+", help="existing simulated capture sets instead")
    ap.add_argument("--json", type=Path)
    args = ap.parse_args(argv)
    results = []
    with tempfile.TemporaryDirectory() as tmp:
        sets = args.capture or []
        if not sets:
            for s in args.seeds:
                p = Path(tmp) / f"seed{s}"
                t0 = time.perf_counter()
                if args.eye_to_hand:
                    args.views = args.views or 12
                    capture_eye_to_hand(p, s, EyeToHandOptions(n_views=args.views))
                else:
                    args.views = args.views or 30
                    capture_sim(p, s, SimCaptureOptions(n_views=args.views, scale=args.scale))
                print(
                    f"captured seed {s}: {args.views} views in {time.perf_counter() - t0:.1f} s",
                    file=sys.stderr,
                )
                sets.append(p)
        for p in sets:
            res = bench_set(p)
            print_set(res)
            results.append(res)
    rmm = [c["ratio_mm"] for r in results for c in r["cameras"].values()]
    rdeg = [c["ratio_deg"] for r in results for c in r["cameras"].values()]
    ref_mm = [c["refined"]["mm"] for r in results for c in r["cameras"].values()]
    best_mm = [c["best_opencv_mm"] for r in results for c in r["cameras"].values()]
    summary = {
        "n_camera_sets": len(rmm),
        "ratio_mm_median": statistics.median(rmm),
        "ratio_mm_max": max(rmm),
        "ratio_deg_median": statistics.median(rdeg),
        "ratio_deg_max": max(rdeg),
        "refined_mm_median": statistics.median(ref_mm),
        "best_opencv_mm_median": statistics.median(best_mm),
    }
    print(
        f"\nrefined / best OpenCV over {len(rmm)} camera calibrations: translation median {summary['ratio_mm_median']:.3f} "
        f"(max {summary['ratio_mm_max']:.3f}), rotation median {summary['ratio_deg_median']:.3f} (max {summary['ratio_deg_max']:.3f}); "
        f"median translation error {summary['refined_mm_median'] * 1000:.1f} um refined vs {summary['best_opencv_mm_median'] * 1000:.1f} um best OpenCV"
    )
    if args.json:
        atomic_write_json(
            args.json,
            {
                "args": vars(args)
                | {"capture": [str(p) for p in args.capture or []], "json": str(args.json)},
                "sets": results,
                "summary": summary,
            },
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
