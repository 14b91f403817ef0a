"""Tracker vs a named peer on the same detections: pycolmap's generalized absolute pose for the rig.

For each configuration of the 2 cm standoff set the plug is placed 2 cm before the target port's mouth and
``--frames`` frames are rendered (with the set's hover between them). Both estimators get the same
detections (oracle or learned) and the same camera rig:

* **ours**: ``Tracker.update`` per frame (association, CAD-constrained GTSAM fit of the board and every
  component, iSAM2 over the frames);
* **peer**: ``pycolmap.estimate_and_refine_generalized_absolute_pose`` (LO-RANSAC + refinement) on the target
  component's keypoints from all frames and cameras as one generalized camera (rig = the first frame's
  TCP), with the correspondences our association found (the peer has no association of its own).

It prints the target port's position and yaw errors of both, and ours / peer (below 1 means ours is better).

    python benchmarks/tracker.py [--n 30] [--seed 2026] [--detector oracle|learned] [--frames 4] [--json PATH]
    python benchmarks/tracker.py --pixel-errors 20               # the learned detector's pixel errors
    python benchmarks/tracker.py --fine-bias 240 --seed 5000 --write-bias tracker/weights/fine_bias.json
    python benchmarks/tracker.py --int8-calibration 24 --seed 5000 --write-int8 tracker/weights/keypoint_int8.pt
    python benchmarks/tracker.py --precisions --n 20 --seed 2026   # latency and accuracy per precision
    python benchmarks/tracker.py --fine-split --n 5 --threads 2    # fine windows: split vs one batch

``--precisions`` runs ``insertkit track diagnose``'s loop once per detector precision (float32, bfloat16,
int8 and what ``auto`` picks here) on the same configurations, one torch thread, and prints each one's
median latency per update, first update, accuracy, and its time / float32's.

``--fine-split`` times the fine pass's forward (the six 96 px windows of rendered standoff scenes, the
auto precision) both ways ``Engine`` can run it with ``--threads`` threads, alternating, on the same
windows: the peer is one batch on one OpenMP team of that many threads, ours the batch split over that
many worker threads with one intra-op thread each (``Engine(x, parallel=True)``). It prints both medians
and split / whole (below 1: the split is faster). On a loaded machine the one-team forward stalls at its
barriers, so the ratio there flatters the split; quote it from an idle machine.

One script (about 550 lines): the tracker's measurements and its peers, one `--flag` each, sharing the set's
scene setup.
"""

from __future__ import annotations

import argparse
import os
import shlex
import sys
import time

import numpy as np
import pycolmap

from insertkit.atomic import atomic_write_json, atomic_write_text
from insertkit.board.config import random_trial_set
from insertkit.calib.camera import CameraModel
from insertkit.tracker.calibration import tracker_cameras
from insertkit.tracker.diagnose import pose_errors
from insertkit.tracker.errors import UnknownTargetError
from insertkit.tracker.keypoints import port_frames
from insertkit.tracker.oracle import OracleConfig, OracleDetector
from insertkit.tracker.scene import placed_components
from insertkit.tracker.synth.scenes import jittered, make_cell, render_views, standoff_tcp, teleport
from insertkit.tracker.tracker import Tracker
from insertkit.tracker.validation import load_set
from insertkit.transforms import Mat4, inv

SET = os.path.join(os.path.dirname(__file__), "..", "datasets", "validation", "standoff_2cm")


def colmap_camera(cam: CameraModel) -> pycolmap.Camera:
    # COLMAP puts pixel centres at +0.5 (OpenCV at 0): shift the principal point and the points alike.
    return pycolmap.Camera(
        model="OPENCV",
        width=cam.width,
        height=cam.height,
        params=[cam.fx, cam.fy, cam.cx + 0.5, cam.cy + 0.5, *cam.dist],
    )


def peer_pose(
    obs: list[tuple[Mat4, CameraModel, np.ndarray, np.ndarray]], cameras: dict[str, CameraModel]
) -> Mat4 | None:
    """world_T_component from (world_T_tcp, camera, pixel, CAD point) rows of several frames."""
    if len(obs) < 6:
        return None
    world_T_rig = obs[0][0]
    keys, cams_from_rig, cams, idx = {}, [], [], []
    for world_T_tcp, cam, _, _ in obs:
        k = (id(world_T_tcp), cam.name)
        if k not in keys:
            keys[k] = len(cams)
            cam_T_rig = inv(world_T_tcp @ cam.tool_T_cam) @ world_T_rig
            cams_from_rig.append(pycolmap.Rigid3d(cam_T_rig[:3, :]))
            cams.append(colmap_camera(cam))
        idx.append(keys[k])
    p2 = np.array([o[2] for o in obs]) + 0.5
    p3 = np.array([o[3] for o in obs])
    opts = pycolmap.RANSACOptions()
    opts.max_error = 4.0
    opts.random_seed = 0
    res = pycolmap.estimate_and_refine_generalized_absolute_pose(p2, p3, idx, cams_from_rig, cams, opts)
    if res is None:
        return None
    rig_T_comp = np.eye(4)
    rig_T_comp[:3, :] = res["rig_from_world"].matrix()
    return world_T_rig @ rig_T_comp


def pixel_errors(vset, cameras, learned, n: int, coarse: bool = True) -> dict:
    """The learned detector's pixel error against the true (depth-tested) projections, per pass: the coarse
    pass on whole views and the fine pass on windows placed from the truth (as the tracker places them,
    with each group's keypoints from its own window). Sets the detector's sigmas; ``fine_by`` holds the
    fine pass's (detected - true) offsets per (camera, type), the data of the bias table.
    Scenes: ``random_trial_set(seed + 1, n)``, cells seeded ``seed + 1000 + i``."""
    from insertkit.tracker.learned import focus_groups
    from insertkit.tracker.oracle import visible_projection
    from insertkit.tracker.scene import placed_components, scene_keypoints

    out = {
        "coarse": [],
        "fine": [],
        "fine_xy": [],
        "coarse_found": 0,
        "fine_found": 0,
        "coarse_n": 0,
        "fine_n": 0,
        "fine_by": {},
    }
    trials = random_trial_set(vset.seed + 1, n, None if vset.plug == "mixed" else vset.plug).trials
    for i, trial in enumerate(trials):
        rng = np.random.default_rng([vset.seed + 1, i])
        cell = make_cell(trial, seed=vset.seed + 1000 + i, camera_scale=vset.camera_scale)
        module, port = trial.task.target_module_name, trial.task.port_name
        world_T_tcp = teleport(cell, standoff_tcp(cell, vset.standoff_m))
        views = render_views(cell, depth=True)
        imgs = {
            k: np.clip(v + rng.normal(0, vset.image_noise_sigma, v.shape), 0, 255).round().astype(np.uint8)
            for k, v in views.rgb.items()
        }
        scene = scene_keypoints(trial.board)
        comp = trial.board.pose.to_matrix() @ placed_components(trial.board)[module][2]
        windows = learned.fine_windows(world_T_tcp, comp, module, port, with_groups=True)
        passes = {"fine": learned.fine(imgs, windows)}
        if coarse:
            passes["coarse"] = learned.coarse(imgs)
        focus = {int(t) for g in focus_groups(module, port) for t in g}
        from insertkit.tracker.keypoints import type_index

        tid = type_index()
        for name, cam in cameras.items():
            uv, vis = visible_projection(cam, world_T_tcp, scene.world_p, views.depth[name])
            for kind, det in passes.items():
                is_fine = kind == "fine"
                want = vis & np.array(
                    [
                        (tid[m].index in focus and inst == module) if is_fine else True
                        for m, inst in zip(scene.names, scene.instances, strict=True)
                    ]
                )
                if is_fine and name in windows:
                    size = learned.config.fine_crop
                    inside = np.zeros(len(uv), bool)
                    for x0, y0, _ in windows[name]:
                        inside |= (
                            (uv[:, 0] >= x0)
                            & (uv[:, 0] < x0 + size)
                            & (uv[:, 1] >= y0)
                            & (uv[:, 1] < y0 + size)
                        )
                    want &= inside
                elif is_fine:
                    continue
                out[f"{kind}_n"] += int(want.sum())
                for k in np.flatnonzero(want):
                    m = np.array([nm == scene.names[k] for nm in det[name].names], bool)
                    if not m.any():
                        continue
                    d = det[name].uv[m] - uv[k]
                    j = int(np.argmin(np.linalg.norm(d, axis=1)))
                    gate = 3.0 if is_fine else 24.0
                    if np.linalg.norm(d[j]) < gate:
                        out[kind].append(float(np.linalg.norm(d[j])))
                        out[f"{kind}_found"] += 1
                        if is_fine:
                            out["fine_xy"].append(d[j].tolist())
                            out["fine_by"].setdefault((name, scene.names[k]), []).append(d[j].tolist())
        cell.close()
    res = {}
    for kind in ("coarse", "fine"):
        e = np.array(out[kind]) if out[kind] else np.array([np.nan])
        res[kind] = {
            "median_px": float(np.median(e)),
            "p90_px": float(np.percentile(e, 90)),
            "rms_px": float(np.sqrt(np.mean(e**2))),
            "recall": out[f"{kind}_found"] / max(1, out[f"{kind}_n"]),
        }
    xy = np.array(out["fine_xy"]).reshape(-1, 2)
    res["fine"]["bias_px"] = xy.mean(0).tolist() if len(xy) else None
    res["fine"]["sigma_axis_px"] = float(np.sqrt(np.mean(xy**2))) if len(xy) else None
    res["fine_by"] = out["fine_by"]
    return res


def compact_json(blob: dict) -> str:
    """JSON with one line per (camera, type) entry of the table."""
    import json

    cams = blob["cameras"]
    head = json.dumps({k: v for k, v in blob.items() if k != "cameras"}, indent=2)[:-2]
    parts = []
    for cam, types in cams.items():
        rows = ",\n".join(f"      {json.dumps(n)}: {json.dumps(e)}" for n, e in types.items())
        parts.append(f"    {json.dumps(cam)}: {{\n{rows}\n    }}")
    return head + ',\n  "cameras": {\n' + ",\n".join(parts) + "\n  }\n}\n"


def bias_table(fine_by: dict, shrink: float = 5.0) -> dict:
    """Per camera and type: the mean offset shrunk towards 0 by n / (n + ``shrink``) (a type seen a few
    times gets a small correction) and the per-axis RMS left after subtracting it."""
    cams: dict[str, dict] = {}
    for (cam, name), rows in sorted(fine_by.items()):
        e = np.array(rows, float).reshape(-1, 2)
        b = e.mean(0) * len(e) / (len(e) + shrink)
        rms = float(np.sqrt(np.mean((e - b) ** 2)))
        cams.setdefault(cam, {})[name] = {
            "bias_px": b.round(4).tolist(),
            "rms_px": round(rms, 4),
            "n": len(e),
        }
    return cams


def int8_calibration_batches(vset, cameras, learned, n: int):
    """Input batches for the int8 activation ranges, as the tracker feeds the network: per scene the three
    coarse views and the fine windows placed from the truth. Scenes as :func:`pixel_errors`'s."""
    import cv2
    import torch

    from insertkit.tracker.nets import to_input

    trials = random_trial_set(vset.seed + 1, n, None if vset.plug == "mixed" else vset.plug).trials
    s, size = learned.config.coarse_scale, learned.config.fine_crop
    for i, trial in enumerate(trials):
        rng = np.random.default_rng([vset.seed + 1, i])
        cell = make_cell(trial, seed=vset.seed + 1000 + i, camera_scale=vset.camera_scale)
        module, port = trial.task.target_module_name, trial.task.port_name
        world_T_tcp = teleport(cell, standoff_tcp(cell, vset.standoff_m))
        views = render_views(cell)
        imgs = {
            k: np.clip(v + rng.normal(0, vset.image_noise_sigma, v.shape), 0, 255).round().astype(np.uint8)
            for k, v in views.rgb.items()
        }
        comp = trial.board.pose.to_matrix() @ placed_components(trial.board)[module][2]
        small = [
            cv2.resize(im, (round(im.shape[1] * s), round(im.shape[0] * s)), interpolation=cv2.INTER_AREA)
            for im in imgs.values()
        ]
        yield to_input(torch.from_numpy(np.stack(small)))
        windows = learned.fine_windows(world_T_tcp, comp, module, port)
        crops = [imgs[c][y0 : y0 + size, x0 : x0 + size] for c, ws in windows.items() for x0, y0 in ws]
        if crops:
            yield to_input(torch.from_numpy(np.stack(crops)))
        cell.close()


def precision_rows(vset, cameras, weights) -> list[dict]:
    """The diagnose loop once per precision on the same configurations (module docstring)."""
    import torch

    from insertkit.tracker.diagnose import summarize
    from insertkit.tracker.engine import int8_supported
    from insertkit.tracker.learned import LearnedConfig, LearnedDetector
    from insertkit.tracker.synth.diagnose import run_set

    torch.set_num_threads(1)
    rows = []
    for precision in ("float32", "bfloat16", "int8", "auto"):
        if precision == "int8" and not int8_supported():
            continue
        det = LearnedDetector(cameras, weights, LearnedConfig(precision=precision))
        records, _ = run_set(vset, cameras, "learned", learned=det)
        summ = summarize(records)
        rows.append(
            {
                "precision": precision,
                "ran": det.engine.precision,
                "reason": det.engine.reason,
                "latency_ms": summ["latency_ms"]["median"],
                "first_ms": summ["latency_first_ms"]["median"],
                "pos_err_mm": summ["pos_err_mm"]["median"],
                "yaw_err_deg": summ["yaw_err_deg"]["median"],
                "wrong_port": summ["wrong_port"],
            }
        )
        print(rows[-1], flush=True)
    base = next(r for r in rows if r["precision"] == "float32")
    print(
        f"\n{'precision':>10} {'ran':>9} {'median ms':>10} {'first ms':>9} {'/ float32':>9} "
        f"{'pos mm':>8} {'yaw deg':>8} {'wrong':>5}"
    )
    for r in rows:
        print(
            f"{r['precision']:>10} {r['ran']:>9} {r['latency_ms']:10.1f} {r['first_ms']:9.1f} "
            f"{r['latency_ms'] / base['latency_ms']:9.2f} {r['pos_err_mm']:8.4f} {r['yaw_err_deg']:8.4f} "
            f"{r['wrong_port']:5d}"
        )
    return rows


def fine_split_rows(vset, cameras, weights, threads: int, repeats: int = 30) -> dict:
    """Median fine-forward time, one batch vs split over ``threads`` threads (module docstring)."""
    import torch

    from insertkit.tracker.learned import LearnedDetector
    from insertkit.tracker.nets import to_input

    det = LearnedDetector(cameras, weights)
    size = det.config.fine_crop
    batches = []
    for i, trial in enumerate(random_trial_set(vset.seed, vset.n, None).trials):
        cell = make_cell(trial, seed=vset.seed + i, camera_scale=vset.camera_scale)
        try:
            world_T_tcp = teleport(cell, standoff_tcp(cell, vset.standoff_m))
            rgb = render_views(cell).rgb
            module, port = trial.task.target_module_name, trial.task.port_name
            world_T_comp = trial.board.pose.to_matrix() @ placed_components(trial.board)[module][2]
            windows = det.fine_windows(world_T_tcp, world_T_comp, module, port)
            crops = [rgb[n][y : y + size, x : x + size] for n in windows for x, y in windows[n]]
            batches.append(to_input(torch.from_numpy(np.stack(crops))))
        finally:
            cell.close()
    torch.set_num_threads(threads)
    times: dict[str, list[float]] = {"whole": [], "split": []}
    with torch.inference_mode():
        for x in batches:  # warm both paths
            det.engine(x), det.engine(x, parallel=True)
        for _ in range(repeats):
            for x in batches:
                for name, parallel in (("whole", False), ("split", True)):
                    t = time.perf_counter()
                    det.engine(x, parallel=parallel)
                    times[name].append(time.perf_counter() - t)
    row = {
        "precision": det.engine.precision,
        "threads": threads,
        "windows": [int(x.shape[0]) for x in batches],
        "whole_ms": float(np.median(times["whole"]) * 1e3),
        "split_ms": float(np.median(times["split"]) * 1e3),
    }
    row["split_over_whole"] = row["split_ms"] / row["whole_ms"]
    print(
        f"fine forward ({row['precision']}, {threads} threads, windows {row['windows']}): one batch "
        f"{row['whole_ms']:.1f} ms, split {row['split_ms']:.1f} ms, split / whole {row['split_over_whole']:.2f}"
    )
    return row


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--n", type=int, default=30)
    ap.add_argument("--seed", type=int, default=None)
    ap.add_argument("--detector", choices=("oracle", "learned"), default="oracle")
    ap.add_argument("--frames", type=int, default=None)
    ap.add_argument("--weights", default=None)
    ap.add_argument("--json", default=None)
    ap.add_argument(
        "--pixel-errors",
        type=int,
        default=0,
        metavar="N",
        help="instead: the learned detector's pixel errors on N fresh standoff scenes",
    )
    ap.add_argument(
        "--fine-bias",
        type=int,
        default=0,
        metavar="N",
        help="instead: measure the fine pass's bias table (uncorrected detector) on N fresh standoff scenes",
    )
    ap.add_argument(
        "--write-bias", default=None, metavar="PATH", help="with --fine-bias: write the table here"
    )
    ap.add_argument(
        "--int8-calibration",
        type=int,
        default=0,
        metavar="N",
        help="instead: measure the int8 activation ranges on N fresh standoff scenes",
    )
    ap.add_argument("--write-int8", default=None, metavar="PATH", help="with --int8-calibration: write here")
    ap.add_argument(
        "--precisions", action="store_true", help="instead: latency and accuracy per detector precision"
    )
    ap.add_argument("--fine-split", action="store_true", help="instead: the fine forward, split vs one batch")
    ap.add_argument("--threads", type=int, default=2, help="with --fine-split: torch threads")
    a = ap.parse_args(argv)
    vset = load_set(SET).with_(n=a.n, seed=a.seed, frames=a.frames)
    cameras = tracker_cameras(scale=vset.camera_scale)
    if a.fine_split:
        row = fine_split_rows(vset, cameras, a.weights, a.threads)
        if a.json:
            atomic_write_json(a.json, {"set": vset.name, "seed": vset.seed, **row})
        return 0
    if a.precisions:
        rows = precision_rows(vset, cameras, a.weights)
        if a.json:
            atomic_write_json(a.json, {"set": vset.name, "seed": vset.seed, "n": vset.n, "rows": rows})
        return 0
    if a.int8_calibration:
        import torch

        from insertkit.tracker.engine import calibrate_int8
        from insertkit.tracker.learned import LearnedConfig, LearnedDetector

        det = LearnedDetector(cameras, a.weights, LearnedConfig(precision="float32"))
        blob = calibrate_int8(det.net, int8_calibration_batches(vset, cameras, det, a.int8_calibration))
        blob["command"] = "python benchmarks/tracker.py " + shlex.join(
            argv if argv is not None else sys.argv[1:]
        )
        blob["scenes"] = f"random_trial_set({vset.seed + 1}, {a.int8_calibration}, None)"
        print(f"int8 ranges from {blob['images']} images ({len(blob['ranges'])} activations)")
        if a.write_int8:
            from insertkit.atomic import atomic_write

            atomic_write(a.write_int8, lambda f: torch.save(blob, f))
            print(f"wrote {a.write_int8}")
        return 0
    learned = None
    if a.detector == "learned":
        from insertkit.tracker.learned import LearnedDetector

        learned = LearnedDetector(cameras, a.weights)
    if a.fine_bias:
        from insertkit.tracker.learned import BIAS_FORMAT, LearnedConfig, LearnedDetector

        raw = LearnedDetector(cameras, a.weights, LearnedConfig(fine_bias=False))
        res = pixel_errors(vset, cameras, raw, a.fine_bias, coarse=False)
        table = bias_table(res.pop("fine_by"))
        e_all = np.array([r["rms_px"] for c in table.values() for r in c.values()])
        print(f"fine (uncorrected): {res['fine']}")
        n_entries = sum(len(c) for c in table.values())
        print(f"{n_entries} (camera, type) entries; RMS after: median {np.median(e_all):.3f}")
        blob = {
            "format": BIAS_FORMAT,
            "command": "python benchmarks/tracker.py "
            + shlex.join(argv if argv is not None else sys.argv[1:]),
            "what": "fine pass (detected - true) pixel offset per camera and keypoint type, mean shrunk by "
            "n / (n + 5); rms_px: per-axis RMS after subtracting it; full-resolution pixels",
            "weights_sha256": raw.net.weights_sha256,
            "scenes": {
                "trials": f"random_trial_set({vset.seed + 1}, {a.fine_bias}, None)",
                "standoff_m": vset.standoff_m,
            },
            "fine_crop": raw.config.fine_crop,
            "fine_refine": raw.config.fine_refine,
            "uncorrected": res["fine"],
            "cameras": table,
        }
        if a.write_bias:
            atomic_write_text(a.write_bias, compact_json(blob))
            print(f"wrote {a.write_bias}")
        return 0
    if a.pixel_errors:
        from insertkit.tracker.learned import LearnedDetector

        res = pixel_errors(vset, cameras, learned or LearnedDetector(cameras, a.weights), a.pixel_errors)
        res.pop("fine_by")
        for kind, r in res.items():
            print(
                f"{kind:>7}: "
                + "  ".join(f"{k} {v:.3f}" if isinstance(v, float) else f"{k} {v}" for k, v in r.items())
            )
        if a.json:
            atomic_write_json(a.json, res)
        return 0
    o = vset.oracle
    oracle = OracleDetector(
        cameras, OracleConfig(o.sigma_px, o.outlier_fraction, tuple(o.outlier_px), o.dropout)
    )
    rows = []
    trials = random_trial_set(vset.seed, vset.n, None if vset.plug == "mixed" else vset.plug).trials
    print(
        f"tracker vs pycolmap {pycolmap.__version__} generalized absolute pose: {vset.n} configurations, "
        f"{vset.frames} frames, {a.detector} detections, seed {vset.seed}",
        flush=True,
    )
    for i, trial in enumerate(trials):
        rng = np.random.default_rng([vset.seed, i])
        cell = make_cell(trial, seed=vset.seed + i, camera_scale=vset.camera_scale)
        module, port = trial.task.target_module_name, trial.task.port_name
        truth = cell.port(module, port).world_T_port
        T0 = standoff_tcp(cell, vset.standoff_m)
        trk = Tracker(cameras, detector=learned)
        trk.set_focus(module, port)
        obs, t_ours, t_peer = [], 0.0, 0.0
        for f in range(vset.frames):
            T = T0 if f == 0 else jittered(T0, rng, vset.hover_pos_sigma_m, vset.hover_rot_sigma_rad)
            world_T_tcp = teleport(cell, T)
            views = render_views(cell, depth=a.detector == "oracle")
            if a.detector == "oracle":
                frame_obs = oracle.detect(trial.board, world_T_tcp, rng, views.depth)
            else:
                frame_obs = {
                    n: np.clip(im + rng.normal(0, vset.image_noise_sigma, im.shape), 0, 255)
                    .round()
                    .astype(np.uint8)
                    for n, im in views.rgb.items()
                }
            t = time.perf_counter()
            r = trk.update(frame_obs, world_T_tcp)
            t_ours += time.perf_counter() - t
            if r.ok and module in r.components:
                obs += [(world_T_tcp, cameras[c], uv, p) for c, _, uv, p in trk.associations(module)]
        cell.close()
        row = {"trial": trial.name, "target": f"{module}/{port}"}
        try:
            est, _ = r.port(module, port)
            row["ours"] = pose_errors(est, truth)
        except UnknownTargetError:
            row["ours"] = None
        t = time.perf_counter()
        comp = peer_pose(obs, cameras)
        t_peer = time.perf_counter() - t
        kind = "nic_card" if module.startswith("nic") else "sc_port"
        row["peer"] = pose_errors(comp @ port_frames()[kind][port], truth) if comp is not None else None
        row["ours_s"], row["peer_s"] = t_ours / vset.frames, t_peer
        rows.append(row)
        o_, p_ = row["ours"], row["peer"]
        print(
            f"  {i + 1:3d} {row['target']:<32} ours {o_['pos_err_mm'] if o_ else float('nan'):.4f} mm "
            f"peer {p_['pos_err_mm'] if p_ else float('nan'):.4f} mm",
            flush=True,
        )
    both = [r for r in rows if r["ours"] and r["peer"]]
    print(f"\n{len(both)} of {len(rows)} configurations solved by both")
    print(f"{'quantity':<26}{'ours':>10}{'pycolmap':>10}{'ours/peer':>11}")
    summary = {}
    for key, unit in (("pos_err_mm", "mm"), ("yaw_err_deg", "deg"), ("rot_err_deg", "deg")):
        for q in (50, 90):
            ours = np.percentile([r["ours"][key] for r in both], q)
            peer = np.percentile([r["peer"][key] for r in both], q)
            label = f"{key[: -4 if unit == 'deg' else -3]} p{q} ({unit})"
            print(f"{label:<26}{ours:>10.4f}{peer:>10.4f}{ours / peer:>11.2f}")
            summary[f"{key}_p{q}"] = {"ours": ours, "peer": peer, "ratio": ours / peer}
    to = np.median([r["ours_s"] for r in rows]) * 1e3
    tp = np.median([r["peer_s"] for r in rows]) * 1e3
    print(
        f"{'time per update (ms)':<26}{to:>10.1f}{tp:>10.1f}{to / tp:>11.2f}   (peer: one solve over all frames)"
    )
    if a.json:
        atomic_write_json(
            a.json, {"detector": a.detector, "n": vset.n, "seed": vset.seed, "summary": summary, "rows": rows}
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
