"""Simulated eye-to-hand capture sets: a camera fixed on the enclosure floor (beside the task board,
looking up), a ChArUco plate carried on the tool beyond the plug, the robot teleported by IK through
tilted and rolled poses in front of the camera. The truth (base_T_cam, tool_T_target, the camera's
intrinsics) is read from the compiled MuJoCo model."""

from __future__ import annotations

import os
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import yaml

from insertkit.calib.camera import CameraModel
from insertkit.calib.captureset import CaptureWriter, staged_output_dir
from insertkit.calib.synth.extras import CharucoPlate, StaticCamera
from insertkit.calib.target import CharucoTarget
from insertkit.transforms import Mat4, inv, make_T, pose_from_dict, pose_to_dict, rot_x, so3_exp

CAMERA = "static"
PLATE = "tool_target"
TRUTH_FORMAT = "insertkit-capture-truth-eye-to-hand/1"
_OPT_FLIP = np.diag([1.0, -1.0, -1.0])


@dataclass(frozen=True)
class EyeToHandOptions:
    n_views: int = 12
    size: tuple[int, int] = (640, 480)
    fovy_deg: float = 50.0
    target: CharucoTarget = field(default_factory=lambda: CharucoTarget(8, 6, 0.02, 0.015, "DICT_4X4_50"))
    plate_beyond_tip: float = 0.01  # m past the plug tip along the tool axis
    height: float = 0.33  # m from the camera to the plate's centre at the home orientation
    max_tilt_deg: float = 35.0
    max_roll_deg: float = 90.0
    offset: float = 0.05  # m spread of the plate centre across the view


@dataclass
class EyeToHandCapture:
    out: Path
    camera: CameraModel  # truth; mount "base": its pose is base_T_cam
    tool_T_target: Mat4
    n_views: int


def load_eye_to_hand_truth(capture_dir: str | Path) -> tuple[CameraModel, Mat4]:
    d = yaml.safe_load((Path(capture_dir) / "truth.yaml").read_text(encoding="utf-8"))
    if d.get("format") != TRUTH_FORMAT:
        raise ValueError(f"{capture_dir}: not an eye-to-hand truth ({d.get('format')!r})")
    c = d["camera"]
    cam = CameraModel(
        CAMERA, c["width"], c["height"], c["fx"], c["fy"], c["cx"], c["cy"],
        tool_T_cam=pose_from_dict(c["base_T_cam"]), mount="base",
    )  # fmt: skip
    return cam, pose_from_dict(d["tool_T_target"])


def capture_eye_to_hand(
    out: str | os.PathLike[str],
    seed: int,
    options: EyeToHandOptions | None = None,
    overwrite: bool = False,
    progress: Callable[[int], None] | None = None,
) -> EyeToHandCapture:
    from insertkit.board.config import random_trial_set
    from insertkit.sim.workcell import Workcell
    from insertkit.sim.world import TABLE_TOP_Z, WORLD_T_ROBOT_BASE, WorldOptions

    opt = options or EyeToHandOptions()
    rng = np.random.default_rng([seed, 11])
    trial = random_trial_set(seed, 1, "sc").trials[0]
    probe = Workcell(trial, seed=seed, options=WorldOptions(camera_scale=0.1), grasp_noise=False)
    home_tcp, tcp_T_tip = probe.world_T_tcp(), probe.spec.tcp_T_tip
    flange = probe.model.body("flange").id
    # the plate hangs from the flange body: its pose is given in the flange frame
    flange_T_tcp = inv(make_T(probe.data.xmat[flange].reshape(3, 3), probe.data.xpos[flange])) @ home_tcp
    probe.close()
    W, H = opt.target.size_m
    # the plate beyond the plug tip, printed side facing along the tool axis (target z = -tool z)
    d = float(tcp_T_tip[2, 3]) + opt.plate_beyond_tip
    R_tt = rot_x(np.pi)
    tcp_T_target0 = make_T(R_tt, np.array([0.0, 0.0, d]) - R_tt @ np.array([W / 2, H / 2, 0.0]))
    centre_home = home_tcp @ np.array([0.0, 0.0, d, 1.0])
    # the camera on the enclosure floor below the home plate, looking up (optical z = world z), tilted a
    # little so the view is not a pure fronto-parallel one
    cam_pos = np.array([centre_home[0], centre_home[1], max(centre_home[2] - opt.height, TABLE_TOP_Z + 0.02)])
    world_T_cam0 = make_T(so3_exp([0.1, -0.08, 0.0]), cam_pos)
    extras = (
        CharucoPlate.at(opt.target, flange_T_tcp @ tcp_T_target0, 0.0, parent="flange", name=PLATE),
        StaticCamera(CAMERA, tuple(map(tuple, world_T_cam0)), opt.fovy_deg),
    )
    cell = Workcell(
        trial, seed=seed, options=WorldOptions(camera_scale=0.1, extras=extras), grasp_noise=False
    )
    m, dd = cell.model, cell.data
    cid = m.camera(CAMERA).id
    base_T_world = inv(WORLD_T_ROBOT_BASE)
    world_T_cam = make_T(dd.cam_xmat[cid].reshape(3, 3) @ _OPT_FLIP, dd.cam_xpos[cid])
    w, h = opt.size
    f = (h / 2) / np.tan(np.deg2rad(m.cam_fovy[cid]) / 2)
    truth = CameraModel(
        CAMERA, w, h, f, f, (w - 1) / 2, (h - 1) / 2, tool_T_cam=base_T_world @ world_T_cam, mount="base"
    )
    pb = m.body(PLATE).id
    world_T_target = make_T(dd.xmat[pb].reshape(3, 3), dd.xpos[pb])
    tool_T_target = inv(cell.world_T_tcp()) @ world_T_target
    lo, hi = m.jnt_range[:6, 0], m.jnt_range[:6, 1]
    accepted: list[np.ndarray] = []
    attempts = 0
    while len(accepted) < opt.n_views and attempts < 80 * opt.n_views:
        attempts += 1
        tilt = np.deg2rad(opt.max_tilt_deg) * np.sqrt(rng.uniform())
        az = rng.uniform(0, 2 * np.pi)
        R = so3_exp(tilt * np.array([np.cos(az), np.sin(az), 0.0])) @ home_tcp[:3, :3]
        R = R @ so3_exp([0.0, 0.0, np.deg2rad(rng.uniform(-1, 1) * opt.max_roll_deg)])
        aim = centre_home[:3] + np.r_[rng.uniform(-1, 1, 2) * opt.offset, rng.uniform(-0.05, 0.05)]
        centre_tool = tool_T_target[:3, :3] @ np.array([W / 2, H / 2, 0.0]) + tool_T_target[:3, 3]
        world_T_tcp = make_T(R, aim - R @ centre_tool)  # the plate's centre at the aim point
        try:
            q = cell.kin.ik(base_T_world @ world_T_tcp, cell.home_q)
        except ValueError:
            continue
        if np.any(q < lo) or np.any(q > hi):
            continue
        cell.place_arm(q)
        wT = cell.world_T_tcp() @ tool_T_target
        pc = (opt.target.corners @ wT[:3, :3].T + wT[:3, 3] - world_T_cam[:3, 3]) @ world_T_cam[:3, :3]
        if (pc[:, 2] <= 0.05).any() or wT[:3, 2] @ world_T_cam[:3, 2] < np.cos(np.deg2rad(60)):
            continue  # behind the camera, or the plate seen edge-on / from its back
        uv = truth.project(pc)
        if not ((uv[:, 0] > 8) & (uv[:, 0] < w - 9) & (uv[:, 1] > 8) & (uv[:, 1] < h - 9)).all():
            continue
        accepted.append(q)
    if len(accepted) < opt.n_views:
        raise RuntimeError(
            f"planned only {len(accepted)} of {opt.n_views} eye-to-hand views in {attempts} attempts"
        )
    with staged_output_dir(out, overwrite) as staging:
        writer = CaptureWriter(staging, opt.target, {CAMERA: (w, h)}, "eye_to_hand")
        for i, q in enumerate(accepted):
            cell.place_arm(q)
            writer.add(f"{i:04d}", base_T_world @ cell.world_T_tcp(), {CAMERA: cell.render(CAMERA, w, h)})
            if progress is not None:
                progress(1)
        writer.write_meta({"source": {"kind": "sim-eye-to-hand", "seed": int(seed)}})
        truth_d = {
            "format": TRUTH_FORMAT,
            "camera": {
                "width": w, "height": h, "fx": float(f), "fy": float(f), "cx": (w - 1) / 2, "cy": (h - 1) / 2,
                "base_T_cam": pose_to_dict(truth.tool_T_cam),
            },
            "tool_T_target": pose_to_dict(tool_T_target),
        }  # fmt: skip
        (staging / "truth.yaml").write_text(yaml.safe_dump(truth_d, sort_keys=False), encoding="utf-8")
    cell.close()
    return EyeToHandCapture(Path(out), truth, tool_T_target, len(accepted))
