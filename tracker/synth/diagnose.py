"""Run the tracker on a validation set in the workcell: the loop behind ``insertkit track diagnose``.

Per configuration (``random_trial_set(seed, n, plug)``): build the cell (grasp noise from ``seed + i``),
teleport the plug tip to ``standoff_m`` before the target port's mouth, then for each of ``frames`` frames
move by a small hover twist, render the wrist views and update a fresh tracker (focused on the task's
target) with either the learned detector on the images (with sensor noise) or the oracle's detections.
Rendering and the oracle are outside the timed update; ``TrackResult.latency_s`` (detection + geometry) is
the latency reported. With an ``IcpConfig`` the last frame's depth also goes to the ICP refinement
(``tracker/icp.py``), with the set's depth noise, and each record gets an ``icp`` part with the same fields
for the refined estimate.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import asdict, dataclass
from typing import TYPE_CHECKING, Any, cast

import numpy as np

from insertkit.board.config import Trial, random_trial_set
from insertkit.calib.camera import CameraModel
from insertkit.tracker.config import TrackerConfig
from insertkit.tracker.diagnose import estimate_fields
from insertkit.tracker.errors import UnknownTargetError
from insertkit.tracker.icp import IcpConfig, refine_port
from insertkit.tracker.oracle import OracleConfig, OracleDetector, visible_projection
from insertkit.tracker.scene import scene_keypoints
from insertkit.tracker.synth.scenes import Views, jittered, make_cell, render_views, standoff_tcp, teleport
from insertkit.tracker.tracker import Tracker
from insertkit.tracker.validation import ValidationSet
from insertkit.transforms import pose_to_dict

if TYPE_CHECKING:
    from insertkit.sim.workcell import Workcell
    from insertkit.tracker.learned import LearnedDetector


@dataclass
class OverlayData:
    image: np.ndarray
    detected: np.ndarray
    true: np.ndarray
    crop: tuple[int, int, int, int] | None
    title: str


def run_set(
    vset: ValidationSet,
    cameras: dict[str, CameraModel],
    detector: str,
    config: TrackerConfig | None = None,
    learned: LearnedDetector | None = None,
    drop_camera: str | None = None,
    progress: Callable[[int, dict], None] | None = None,
    icp: IcpConfig | None = None,
) -> tuple[list[dict], OverlayData | None]:
    """Per-configuration records (see ``tracker/diagnose.py`` for the error definitions)."""
    if detector not in ("oracle", "learned"):
        raise ValueError(f"detector {detector!r}; use oracle or learned")
    config = config or TrackerConfig()
    o = vset.oracle
    oracle = OracleDetector(
        cameras,
        OracleConfig(
            o.sigma_px, o.outlier_fraction, cast(tuple[float, float], tuple(o.outlier_px)), o.dropout
        ),
    )
    trials = random_trial_set(vset.seed, vset.n, None if vset.plug == "mixed" else vset.plug).trials
    records: list[dict] = []
    overlay: OverlayData | None = None
    for i, trial in enumerate(trials):
        rng = np.random.default_rng([vset.seed, i])
        cell = make_cell(trial, seed=vset.seed + i, camera_scale=vset.camera_scale)
        try:
            module, port = trial.task.target_module_name, trial.task.port_name
            true_ports = {k: p.world_T_port for k, p in cell.spec.ports.items()}
            world_T_port_true = cell.port(module, port).world_T_port
            T0 = standoff_tcp(cell, vset.standoff_m)
            tracker = Tracker(cameras, config, detector=learned if detector == "learned" else None)
            tracker.set_focus(module, port)
            lat, degraded, result = [], 0, None
            for f in range(vset.frames):
                T = T0 if f == 0 else jittered(T0, rng, vset.hover_pos_sigma_m, vset.hover_rot_sigma_rad)
                world_T_tcp = teleport(cell, T)
                last = f == vset.frames - 1
                views = render_views(cell, depth=detector == "oracle" or i == 0 or (icp is not None and last))
                if detector == "oracle":
                    obs = oracle.detect(trial.board, world_T_tcp, rng, views.depth)
                else:
                    obs = {}
                    for n, img in views.rgb.items():
                        noisy = img.astype(np.float32) + rng.normal(0, vset.image_noise_sigma, img.shape)
                        obs[n] = np.clip(noisy, 0, 255).round().astype(np.uint8)
                depth = dict(views.depth or {})
                if drop_camera is not None:
                    obs.pop(drop_camera, None)
                    depth.pop(drop_camera, None)
                result = tracker.update(obs, world_T_tcp)
                lat.append(result.latency_s * 1e3)
                degraded += int(result.degraded)
            rec: dict[str, Any] = {
                "trial": trial.name,
                "config_index": i,
                "target": {"module": module, "port": port},
                "plug": trial.task.plug_type,
                "present_modules": trial.board.present_modules(),
                "true_world_T_port": pose_to_dict(world_T_port_true),
                "est_world_T_port": None,
                "cov6": None,
                "pos_err_mm": None,
                "yaw_err_deg": None,
                "rot_err_deg": None,
                "wrong_port": None,
                "found_modules": list(result.modules) if result is not None else [],
                "latency_ms": lat,
                "timings_ms": {k: v * 1e3 for k, v in (result.timings_s if result else {}).items()},
                "degraded_updates": degraded,
                "warnings": list(result.warnings) if result is not None else [],
            }
            if result is not None and result.ok:
                try:
                    est, cov = result.port(module, port)
                except UnknownTargetError as exc:
                    rec["warnings"].append(str(exc))
                else:
                    rec.update(estimate_fields(est, world_T_port_true, (module, port), true_ports))
                    rec["cov6"] = cov.tolist()
                    if icp is not None:
                        # drawn after the last update, so the tracker's inputs are the same with or without
                        sigma = vset.depth_noise_sigma_m
                        if sigma > 0:
                            depth = {
                                k: (d + rng.normal(0, sigma, d.shape)).astype(d.dtype)
                                for k, d in depth.items()
                            }
                        refined, report = refine_port(result, module, port, depth, cameras, world_T_tcp, icp)
                        rec["icp"] = {
                            **estimate_fields(refined, world_T_port_true, (module, port), true_ports),
                            "latency_ms": [report.latency_s * 1e3],
                            "report": asdict(report),
                        }
            if icp is not None and "icp" not in rec:
                rec["icp"] = {"est_world_T_port": None, "latency_ms": [], "report": None}
            records.append(rec)
            if i == 0:
                overlay = _overlay(cell, trial, tracker, views, cameras, module, detector)
            if progress is not None:
                progress(i + 1, rec)
        finally:
            cell.close()
    return records, overlay


def _overlay(
    cell: Workcell,
    trial: Trial,
    tracker: Tracker,
    views: Views,
    cameras: dict[str, CameraModel],
    module: str,
    detector: str,
) -> OverlayData | None:
    cam_name = (
        "center"
        if "center" in (tracker.last_detections or {})
        else next(iter(tracker.last_detections or {}), None)
    )
    if cam_name is None:
        return None
    # cam_name is one of the tracker's detections; the first view is rendered with depth
    assert tracker.last_detections is not None and views.depth is not None
    det = tracker.last_detections[cam_name]
    scene = scene_keypoints(trial.board)
    uv, vis = visible_projection(cameras[cam_name], views.world_T_tcp, scene.world_p, views.depth[cam_name])
    # only the keypoint types the detector reported, so the two sets compare like with like
    names = set(det.names)
    keep = vis & np.array([n in names for n in scene.names])
    target = vis & np.array([i == module for i in scene.instances])
    crop = None
    if target.any():
        c = uv[target].mean(0)
        crop = (int(c[0] - 160), int(c[1] - 140), int(c[0] + 160), int(c[1] + 140))
    return OverlayData(
        views.rgb[cam_name],
        det.uv,
        uv[keep],
        crop,
        f"{trial.name}, {cam_name} camera, last frame ({detector})",
    )


__all__ = ["OverlayData", "run_set"]
