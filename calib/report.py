"""The calibration report: per-camera RMS, per-view residuals, a residual map (PNG), the projection
uncertainty at 10-30 cm (px and mm), the spread of the OpenCV hand-eye seeds against the refined result,
and warnings for weak data. Text for people, JSON for scripts; units in the key names."""

from __future__ import annotations

import io
import os
from collections.abc import Callable
from pathlib import Path
from typing import Any, BinaryIO, cast

import numpy as np

from insertkit.atomic import atomic_write, atomic_write_json, atomic_write_text
from insertkit.calib.camera import DISTORTION_TERMS
from insertkit.calib.handeye import ALL_METHODS, pose_error
from insertkit.calib.pipeline import CalibrationRun
from insertkit.calib.uncertainty import projection_uncertainty
from insertkit.transforms import Mat4, inv, make_T, so3_log

# Weak-data thresholds (documented in docs/calibrate.md).
MIN_ROTATION_SPAN_DEG = 30.0  # largest angle between two tool orientations
MIN_SECOND_AXIS_DEG = 10.0  # rotation spread about a second axis
MIN_COVERAGE = 0.6  # fraction of a 6x6 image grid with corners
MIN_EXTENT = 0.6  # corner extent (1st-99th percentile) as a fraction of width and height
FEW_VIEWS = 15
MAX_UNCERTAINTY_PX_20CM = 0.5
MAX_OUTLIERS = 0.02  # fraction of corners beyond 4 sigma


def _rotation_stats(Rs: list[np.ndarray]) -> tuple[float, float]:
    span = 0.0
    for i in range(len(Rs)):
        for j in range(i + 1, len(Rs)):
            span = max(span, float(np.linalg.norm(so3_log(Rs[i].T @ Rs[j]))))
    R0 = Rs[0]
    logs = np.array([so3_log(R0.T @ R) for R in Rs])
    logs -= logs.mean(0)
    sv = np.linalg.svd(logs, compute_uv=False) / np.sqrt(len(Rs))
    return float(np.rad2deg(span)), float(np.rad2deg(sv[1] if len(sv) > 1 else 0.0))


def _coverage(points: np.ndarray, size: tuple[int, int], cells: int = 6) -> tuple[float, float, float]:
    w, h = size
    ix = np.clip((points[:, 0] / w * cells).astype(int), 0, cells - 1)
    iy = np.clip((points[:, 1] / h * cells).astype(int), 0, cells - 1)
    occupied = len(set(zip(ix.tolist(), iy.tolist(), strict=True))) / cells**2
    ex = (np.percentile(points[:, 0], 99) - np.percentile(points[:, 0], 1)) / w
    ey = (np.percentile(points[:, 1], 99) - np.percentile(points[:, 1], 1)) / h
    return occupied, float(ex), float(ey)


def chain_vs_pnp(run: CalibrationRun, camera: str) -> dict[str, float]:
    """Mean difference between the calibrated chain's cam_T_target and each view's own PnP pose (with
    the calibrated intrinsics): the ROS-Industrial peer's consistency figure."""
    import cv2

    cal = run.calibration
    cam = cal.cameras[camera]
    eth = cam.mount == "base"
    # Both are set where the calibration has cameras of that mount.
    B = cast(Mat4, cal.tool_T_target if eth else cal.base_T_target)
    poses = {v.id: (inv(v.base_T_tcp) if eth else v.base_T_tcp) for v in run.capture.views}
    dist = np.asarray(cam.dist, dtype=float)
    mm, deg = [], []
    for r in run.refined.residuals:
        if r.camera != camera:
            continue
        d = next(x for x in run.intrinsics[camera].detections if x.view_id == r.view_id)
        ok, rv, tv = cv2.solvePnP(d.object_points, d.image_points, cam.K, dist, flags=cv2.SOLVEPNP_IPPE)
        if not ok:
            continue
        rv, tv = cv2.solvePnPRefineLM(d.object_points, d.image_points, cam.K, dist, rv, tv)
        pnp = make_T(cv2.Rodrigues(rv)[0], np.ravel(tv))
        chain = inv(poses[r.view_id] @ cam.tool_T_cam) @ B
        a, b = pose_error(chain, pnp)
        mm.append(a)
        deg.append(b)
    return {
        "mean_mm": float(np.mean(mm)),
        "mean_deg": float(np.mean(deg)),
        "max_mm": float(np.max(mm)),
        "max_deg": float(np.max(deg)),
        "views": len(mm),
    }


def build_report(run: CalibrationRun) -> dict[str, Any]:
    cal, res, cs = run.calibration, run.refined, run.capture
    warnings: list[str] = []
    base_T_tcp = {v.id: v.base_T_tcp for v in cs.views}
    cams: dict[str, Any] = {}
    for name, cam in cal.cameras.items():
        rs = [r for r in res.residuals if r.camera == name]
        allr = np.concatenate([r.residual for r in rs])
        norms = np.linalg.norm(allr, axis=1)
        w = np.concatenate([r.weight for r in rs])
        pts = np.concatenate([r.image_points for r in rs])
        occupied, ex, ey = _coverage(pts, (cam.width, cam.height))
        unc = projection_uncertainty(cam, cal.covariances[name])
        sig = cal.covariances[name].sigmas()
        seeds: dict[str, dict[str, Any]] = {}
        for s in run.seeds[name]:
            if s.tool_T_cam is None:
                seeds[s.method] = {"failed": s.error}
                continue
            mm, deg = pose_error(s.tool_T_cam, cam.tool_T_cam)
            seeds[s.method] = {"vs_refined_mm": mm, "vs_refined_deg": deg, "seed_rms_px": s.rms_px}
        ok = [v for v in seeds.values() if "failed" not in v]
        spread_mm = max((v["vs_refined_mm"] for v in ok), default=float("nan"))
        Rs = [base_T_tcp[r.view_id][:3, :3] for r in rs]
        pose_name = cam.mount_pose_name
        span_deg, second_deg = _rotation_stats(Rs)
        intr = run.intrinsics[name]
        entry = {
            "setup": "eye_to_hand" if cam.mount == "base" else "eye_in_hand",
            "intrinsics_source": cal.info.get("intrinsics", {}).get(name, "estimated"),
            pose_name: {"xyz_m": cam.tool_T_cam[:3, 3].tolist()},
            "chain_vs_pnp": chain_vs_pnp(run, name),
            "image_size": [cam.width, cam.height],
            "views_used": len(rs),
            "views_skipped": [
                {"view": s.view_id, "reason": s.reason} for s in run.detections.skipped if s.camera == name
            ],
            "views_rejected": [{"view": v, "reason": why} for v, why in intr.rejected_views.items()],
            "corners_used": len(norms),
            "corners_rejected": intr.rejected_corners,
            "corners_downweighted": int((w < 1).sum()),
            "corners_beyond_4sigma": int((norms > 4 * cal.sigma_px[name]).sum()),
            "rms_px": float(np.sqrt((norms**2).mean())),
            "rms_inliers_px": float(np.sqrt((norms[w >= 1] ** 2).mean())) if (w >= 1).any() else float("nan"),
            "median_px": float(np.median(norms)),
            "max_px": float(norms.max()),
            "sigma_px": cal.sigma_px[name],
            "opencv_rms_px": intr.rms_px,
            "intrinsics": {
                "fx": cam.fx,
                "fy": cam.fy,
                "cx": cam.cx,
                "cy": cam.cy,
                "distortion_model": cam.distortion_model,
                "dist": dict(zip(DISTORTION_TERMS[cam.distortion_model], cam.dist, strict=True)),
            },
            "sigmas": {
                "fx_px": sig["fx"],
                "fy_px": sig["fy"],
                "cx_px": sig["cx"],
                "cy_px": sig["cy"],
                "mount_pose": pose_name,
                "mount_rot_deg": [float(np.rad2deg(sig[k])) for k in ("rx", "ry", "rz")],
                "mount_trans_mm": [sig[k] * 1000 for k in ("x", "y", "z")],
            },
            "projection_uncertainty": unc,
            "per_view": {r.view_id: {"rms_px": r.rms_px, "corners": len(r.ids)} for r in rs},
            # ChArUco: corners per image with OpenCV's default settings and with the tuned detector
            "corners_default_vs_tuned": {
                v: {"default": a, "tuned": b}
                for (c, v), (a, b) in run.detections.corner_counts.items()
                if c == name
            },
            "coverage": {"grid_6x6_fraction": occupied, "extent_x": ex, "extent_y": ey},
            "rotation": {"span_deg": span_deg, "second_axis_deg": second_deg},
            "seeds": seeds,
            "seed_spread_mm": spread_mm,
        }
        choice = run.distortion_choices.get(name)
        if choice is not None:
            entry["distortion_models"] = {
                "held_out_rms_px": choice.held_out_rms_px,
                "fit_rms_px": choice.fit_rms_px,
                "winner": choice.winner,
                "gain_vs_plumb_bob": choice.gain,
                "folds": choice.folds,
                "used": cam.distortion_model,
            }
        cams[name] = entry
        if len(rs) < FEW_VIEWS:
            warnings.append(f"{name}: only {len(rs)} usable views; 20-40 give stable intrinsics")
        if span_deg < MIN_ROTATION_SPAN_DEG:
            warnings.append(
                f"{name}: too little rotation (largest angle between tool orientations {span_deg:.1f} deg < "
                f"{MIN_ROTATION_SPAN_DEG:.0f}); hand-eye translation is weakly constrained: tilt the tool up to 45 deg"
            )
        elif second_deg < MIN_SECOND_AXIS_DEG:
            warnings.append(
                f"{name}: rotations mostly about one axis (spread about the second axis {second_deg:.1f} deg); "
                "tilt the tool in different directions"
            )
        if occupied < MIN_COVERAGE or min(ex, ey) < MIN_EXTENT:
            warnings.append(
                f"{name}: board only near the image centre (corners in {occupied:.0%} of a 6x6 grid, extent "
                f"{ex:.0%} x {ey:.0%} of the image); distortion is extrapolated at the edges: add views with the "
                "board in the corners of the image"
            )
        if unc["20cm"]["max_px"] > MAX_UNCERTAINTY_PX_20CM:
            warnings.append(
                f"{name}: projection uncertainty at 20 cm up to {unc['20cm']['max_px']:.2f} px (> "
                f"{MAX_UNCERTAINTY_PX_20CM}); add views, close-ups and tilts"
            )
        outliers = float((norms > 4 * cal.sigma_px[name]).mean())
        if outliers > MAX_OUTLIERS:
            warnings.append(
                f"{name}: {outliers:.1%} of corners beyond 4 sigma ({4 * cal.sigma_px[name]:.2f} px); check for "
                "blur, glare, occlusion or a bent board"
            )
        if len(ok) < len(ALL_METHODS):
            failed = [m for m, v in seeds.items() if "failed" in v]
            warnings.append(f"{name}: OpenCV hand-eye method(s) failed: {', '.join(failed)}")
    skipped = [{"camera": s.camera, "view": s.view_id, "reason": s.reason} for s in run.detections.skipped]
    return {
        "capture": str(cs.root),
        "views": len(cs.views),
        "target": cs.target.to_dict(),
        "min_corners": run.min_corners,
        "cameras": cams,
        **{
            f"{key}_sigma": {
                "rot_deg": [float(np.rad2deg(np.sqrt(v))) for v in np.diag(C)[:3]],
                "trans_mm": [float(np.sqrt(v) * 1000) for v in np.diag(C)[3:]],
            }
            for key, C in (("base_T_target", cal.base_T_target_cov), ("tool_T_target", cal.tool_T_target_cov))
            if C is not None
        },
        "refinement": {
            "iterations": res.iterations,
            "converged": res.converged,
            "initial_cost": res.initial_cost,
            "final_cost": res.final_cost,
            "loss": "huber",
        },
        "skipped": skipped,
        "warnings": warnings,
    }


def report_text(rep: dict[str, Any]) -> str:
    lines = [f"calibration of {rep['capture']} ({rep['views']} captures)", ""]
    hdr = f"{'camera':<8} {'views':>5} {'corners':>7} {'RMS px':>7} {'max px':>7} {'fx':>9} {'fy':>9} {'cx':>8} {'cy':>8}"
    lines.append(hdr)
    for n, c in rep["cameras"].items():
        i = c["intrinsics"]
        lines.append(
            f"{n:<8} {c['views_used']:>5} {c['corners_used']:>7} {c['rms_px']:>7.3f} {c['max_px']:>7.3f} "
            f"{i['fx']:>9.2f} {i['fy']:>9.2f} {i['cx']:>8.2f} {i['cy']:>8.2f}"
        )
    lines += [""] + [
        f"  {n:<8} {c['setup']}, intrinsics {c['intrinsics_source']}; chain vs per-view PnP: mean "
        f"{c['chain_vs_pnp']['mean_mm']:.2f} mm / {c['chain_vs_pnp']['mean_deg']:.3f} deg"
        for n, c in rep["cameras"].items()
    ]
    counts = [
        (n, c["corners_default_vs_tuned"]) for n, c in rep["cameras"].items() if c["corners_default_vs_tuned"]
    ]
    if counts:
        k = rep["min_corners"]
        lines += [
            "",
            f"ChArUco corners: OpenCV's defaults -> the detector tuned for partly seen boards, run where the defaults gave < {k}",
        ]
        for n, per in counts:
            ran = {v: c for v, c in per.items() if c["default"] < k}
            shown = (
                ", ".join(f"{v} {c['default']}->{c['tuned']}" for v, c in ran.items()) or "no image needed it"
            )
            saved = sum(c["tuned"] >= k for c in ran.values())
            lines.append(f"  {n:<8} {shown}; {saved} image(s) usable only with the tuned detector")
    studies = [(n, c["distortion_models"]) for n, c in rep["cameras"].items() if "distortion_models" in c]
    if studies:
        lines += [
            "",
            "distortion models by held-out reprojection RMS px (k-fold over views; fit RMS in brackets)",
        ]
        for n, d in studies:
            parts = [f"{m} {v:.4f} ({d['fit_rms_px'][m]:.4f})" for m, v in d["held_out_rms_px"].items()]
            win = f"winner {d['winner']} ({d['gain_vs_plumb_bob']:.1%} below plumb_bob)"
            note = "" if d["winner"] == d["used"] else f"; solved with {d['used']} as asked (--distortion)"
            lines.append(f"  {n:<8} " + ", ".join(parts) + f"; {win}{note}")
    lines += ["", "1-sigma: focal px, principal point px, mount pose rotation deg / translation mm"]
    for n, c in rep["cameras"].items():
        s = c["sigmas"]
        lines.append(
            f"  {n:<8} f {s['fx_px']:.3f}/{s['fy_px']:.3f}  pp {s['cx_px']:.3f}/{s['cy_px']:.3f}  "
            f"{s['mount_pose']} rot {max(s['mount_rot_deg']):.4f}  trans {max(s['mount_trans_mm']):.4f}"
        )
    lines += [
        "",
        "projection uncertainty of a tool-frame point (1-sigma worst axis, median / max over the image)",
    ]
    for n, c in rep["cameras"].items():
        parts = [
            f"{k}: {u['median_px']:.3f}/{u['max_px']:.3f} px = {u['median_mm']:.4f}/{u['max_mm']:.4f} mm"
            for k, u in c["projection_uncertainty"].items()
        ]
        lines.append(f"  {n:<8} " + "; ".join(parts))
    lines += ["", "OpenCV hand-eye seeds vs the refined mount pose (mm / deg; seed RMS px)"]
    for n, c in rep["cameras"].items():
        parts = []
        for m, v in c["seeds"].items():
            parts.append(
                f"{m} FAILED"
                if "failed" in v
                else f"{m} {v['vs_refined_mm']:.3f}/{v['vs_refined_deg']:.4f} ({v['seed_rms_px']:.2f})"
            )
        lines.append(f"  {n:<8} " + ", ".join(parts))
    if rep["skipped"]:
        lines += ["", f"skipped images ({len(rep['skipped'])}):"]
        lines += [f"  {s['camera']}/{s['view']}: {s['reason']}" for s in rep["skipped"]]
    rejected = [(n, v) for n, c in rep["cameras"].items() for v in c["views_rejected"]]
    if rejected:
        lines += ["", "views rejected as outliers:"] + [
            f"  {n}/{v['view']}: {v['reason']}" for n, v in rejected
        ]
    r = rep["refinement"]
    lines += [
        "",
        f"refinement: {'converged' if r['converged'] else 'NOT converged'} in {r['iterations']} iterations",
    ]
    lines += ["", "warnings:" if rep["warnings"] else "warnings: none"]
    lines += [f"  - {w}" for w in rep["warnings"]]
    return "\n".join(lines) + "\n"


def _bytes_writer(data: bytes) -> Callable[[BinaryIO], object]:
    return lambda f: f.write(data)


def residual_map_png(run: CalibrationRun, camera: str) -> bytes:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    cam = run.calibration.cameras[camera]
    rs = [r for r in run.refined.residuals if r.camera == camera]
    pts = np.concatenate([r.image_points for r in rs])
    res = np.concatenate([r.residual for r in rs])
    n = np.linalg.norm(res, axis=1)
    fig, axes = plt.subplots(1, 2, figsize=(12, 5.2))
    ax = axes[0]
    vmax = max(float(np.percentile(n, 99)), 1e-6)
    sc = ax.scatter(pts[:, 0], pts[:, 1], c=n, s=4, cmap="viridis", vmin=0, vmax=vmax)
    scale = 0.05 * cam.width / max(float(np.percentile(n, 95)), 1e-6)
    ax.quiver(pts[:, 0], pts[:, 1], res[:, 0] * scale, res[:, 1] * scale, angles="xy", scale_units="xy", scale=1,
              width=0.0015, color="k", alpha=0.5)  # fmt: skip
    ax.set_xlim(0, cam.width)
    ax.set_ylim(cam.height, 0)
    ax.set_aspect("equal")
    ax.set_title(f"{camera}: residuals (arrows x{scale:.0f})")
    fig.colorbar(sc, ax=ax, label="|residual| px")
    cells = 12
    grid = np.full((cells, cells), np.nan)
    ix = np.clip((pts[:, 0] / cam.width * cells).astype(int), 0, cells - 1)
    iy = np.clip((pts[:, 1] / cam.height * cells).astype(int), 0, cells - 1)
    for i in range(cells):
        for j in range(cells):
            m = (ix == j) & (iy == i)
            if m.any():
                grid[i, j] = np.sqrt((n[m] ** 2).mean())
    im = axes[1].imshow(grid, extent=(0, cam.width, cam.height, 0), cmap="magma", vmin=0)
    axes[1].set_title(f"{camera}: RMS per cell (px); blank = no corners")
    fig.colorbar(im, ax=axes[1], label="RMS px")
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=90)
    plt.close(fig)
    return buf.getvalue()


def write_report(run: CalibrationRun, rep: dict[str, Any], stem: str | os.PathLike[str]) -> list[Path]:
    """Write <stem>.report.txt, <stem>.report.json and <stem>.residuals_<camera>.png (each atomically)."""
    stem = Path(stem)
    paths = [
        atomic_write_text(stem.with_name(stem.name + ".report.txt"), report_text(rep)),
        atomic_write_json(stem.with_name(stem.name + ".report.json"), rep),
    ]
    for cam in run.calibration.cameras:
        png = residual_map_png(run, cam)
        paths.append(atomic_write(stem.with_name(f"{stem.name}.residuals_{cam}.png"), _bytes_writer(png)))
    return paths
