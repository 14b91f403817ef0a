"""Simulated capture sets: a ChArUco plate fixed in the workcell, the robot teleported by IK through a
planned set of diverse poses (tilts up to ~45 deg in every direction, rolls about the tool axis,
close-ups), the three wrist cameras rendered at the requested resolution, and the ground truth, read
from the compiled MuJoCo model (what the renderer does), written beside it."""

from __future__ import annotations

import os
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import yaml

from insertkit.calib.camera import CAMERA_NAMES, CameraModel
from insertkit.calib.captureset import CaptureWriter, staged_output_dir
from insertkit.calib.synth.extras import PLATE_BODY, CameraMountError, CharucoPlate
from insertkit.calib.synth.truth import truth_dict
from insertkit.calib.target import CharucoTarget
from insertkit.transforms import Mat4, inv, make_T, rot_x, so3_exp

if TYPE_CHECKING:
    from insertkit.sim.workcell import Workcell

_OPT_FLIP = np.diag([1.0, -1.0, -1.0])


@dataclass(frozen=True)
class SimCaptureOptions:
    n_views: int = 30
    scale: float = 1.0  # wrist camera resolution relative to 1152 x 1024
    target: CharucoTarget = field(default_factory=CharucoTarget)
    max_tilt_deg: float = 45.0
    max_roll_deg: float = 120.0  # about the tool axis, from the home orientation
    tcp_distance: tuple[float, float] = (0.10, 0.24)  # TCP to the board along the tool axis (m)
    closeup_distance: tuple[float, float] = (0.045, 0.10)
    closeup_fraction: float = 0.35
    board_offset: tuple[float, float] = (0.08, 0.06)  # aim point spread on the board (m)
    min_visible: float = 0.3  # fraction of the board's corners each camera must see (predicted)
    mount_error: bool = True  # seeded camera pose and focal errors, so the truth is not the nominal rig
    # The cell (trial, board placement, camera mount errors) comes from `cell_seed` (default: the capture's
    # seed); the poses from the seed. Two captures of one cell: same cell_seed, different seeds.
    cell_seed: int | None = None


@dataclass
class SimCapture:
    out: Path
    trial: str
    cameras: dict[str, CameraModel]  # truth
    base_T_target: Mat4  # truth
    n_views: int
    attempts: int


def _truth_cameras(cell: Workcell, scale_sizes: dict[str, tuple[int, int]]) -> dict[str, CameraModel]:
    import mujoco

    m, d = cell.model, cell.data
    world_T_tcp = cell.world_T_tcp()
    cams = {}
    for name in CAMERA_NAMES:
        cid = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_CAMERA, name)
        world_T_opt = make_T(d.cam_xmat[cid].reshape(3, 3) @ _OPT_FLIP, d.cam_xpos[cid])
        w, h = scale_sizes[name]
        f = (h / 2) / np.tan(np.deg2rad(m.cam_fovy[cid]) / 2)  # MuJoCo: square pixels, vertical fov
        cams[name] = CameraModel(
            name, w, h, f, f, (w - 1) / 2, (h - 1) / 2, tool_T_cam=inv(world_T_tcp) @ world_T_opt
        )
    return cams


def _visible(
    cams: dict[str, CameraModel], world_T_tcp: Mat4, world_T_target: Mat4, target: CharucoTarget, frac: float
) -> bool:
    pts = target.corners @ world_T_target[:3, :3].T + world_T_target[:3, 3]
    normal = world_T_target[:3, 2]
    for cam in cams.values():
        world_T_cam = world_T_tcp @ cam.tool_T_cam
        if abs(world_T_cam[:3, 2] @ normal) < np.cos(np.deg2rad(65)):  # too oblique
            return False
        pc = (pts - world_T_cam[:3, 3]) @ world_T_cam[:3, :3]
        if (pc[:, 2] <= 0.05).any():
            return False
        uv = cam.project(pc)
        inside = (uv[:, 0] > 5) & (uv[:, 0] < cam.width - 6) & (uv[:, 1] > 5) & (uv[:, 1] < cam.height - 6)
        if inside.mean() < frac:
            return False
    return True


def _sample_tcp(
    rng: np.random.Generator, opt: SimCaptureOptions, world_T_target: Mat4, home_R: np.ndarray, closeup: bool
) -> Mat4:
    W, H = opt.target.size_m
    aim_t = np.array(
        [
            W / 2 + rng.uniform(-1, 1) * opt.board_offset[0],
            H / 2 + rng.uniform(-1, 1) * opt.board_offset[1],
            0.0,
        ]
    )
    aim = world_T_target[:3, :3] @ aim_t + world_T_target[:3, 3]
    tilt = np.deg2rad(opt.max_tilt_deg) * np.sqrt(rng.uniform())  # more samples at large tilts
    az = rng.uniform(0, 2 * np.pi)
    R_tilt = so3_exp(tilt * np.array([np.cos(az), np.sin(az), 0.0]))
    R = R_tilt @ home_R @ so3_exp([0.0, 0.0, np.deg2rad(rng.uniform(-1, 1) * opt.max_roll_deg)])
    # home_R's z is straight down; R's z is the tool axis tilted by `tilt`
    lo, hi = opt.closeup_distance if closeup else opt.tcp_distance
    dist = rng.uniform(lo, hi)
    return make_T(R, aim - R[:, 2] * dist)  # the TCP `dist` before the aim point, on the tool axis


def capture_sim(
    out: str | os.PathLike[str],
    seed: int,
    options: SimCaptureOptions | None = None,
    overwrite: bool = False,
    progress: Callable[[int], None] | None = None,
) -> SimCapture:
    """Make a capture set in the workcell (teleport-by-IK, mj_forward, render) with truth.yaml beside it."""
    from insertkit.board.config import random_trial_set
    from insertkit.sim.workcell import Workcell
    from insertkit.sim.world import TABLE_TOP_Z, WORLD_T_ROBOT_BASE, WorldOptions

    opt = options or SimCaptureOptions()
    cell_seed = seed if opt.cell_seed is None else opt.cell_seed
    rng = np.random.default_rng(seed)
    cell_rng = np.random.default_rng([cell_seed, 7])
    trial = random_trial_set(cell_seed, 1, "sc").trials[0]  # the smallest plug: it hides the least board
    probe = Workcell(trial, seed=cell_seed, options=WorldOptions(camera_scale=0.1), grasp_noise=False)
    home_tcp = probe.world_T_tcp()
    plate_z = max(probe.board_top_z() + 0.03, TABLE_TOP_Z + 0.06)
    probe.close()
    W, H = opt.target.size_m
    R_t = rot_x(np.pi)  # target x = world x, y = -world y, z = down
    centre = np.array([home_tcp[0, 3], home_tcp[1, 3], plate_z])
    world_T_target = make_T(R_t, centre - R_t @ np.array([W / 2, H / 2, 0.0]))
    extras: list = [CharucoPlate.at(opt.target, world_T_target, TABLE_TOP_Z)]
    if opt.mount_error:
        extras.append(CameraMountError.sample(cell_rng, CAMERA_NAMES))
    cell = Workcell(
        trial,
        seed=cell_seed,
        options=WorldOptions(camera_scale=opt.scale, extras=tuple(extras)),
        grasp_noise=False,
    )
    m, d = cell.model, cell.data
    body = m.body(PLATE_BODY).id
    world_T_target = make_T(d.xmat[body].reshape(3, 3), d.xpos[body])  # as compiled
    sizes = {n: (c.width, c.height) for n, c in cell.spec.cameras.items()}
    truth = _truth_cameras(cell, sizes)
    lo, hi = m.jnt_range[:6, 0], m.jnt_range[:6, 1]
    home_R = home_tcp[:3, :3]
    base_T_world = inv(WORLD_T_ROBOT_BASE)
    plate_n = world_T_target[:3, 2]
    attempts = 0
    accepted: list[np.ndarray] = []
    while len(accepted) < opt.n_views and attempts < 60 * opt.n_views:
        attempts += 1
        closeup = rng.uniform() < opt.closeup_fraction
        world_T_tcp = _sample_tcp(rng, opt, world_T_target, home_R, closeup)
        try:
            q = cell.kin.ik(base_T_world @ world_T_tcp, cell.home_q)
        except ValueError:
            continue
        if np.any(q < lo) or np.any(q > hi):
            continue
        cell.place_arm(q)
        tcp = cell.world_T_tcp()
        # everything of the tool stays above the plate (its height = -z in the target frame)
        tip_h = -(inv(world_T_target) @ cell.world_T_tip())[2, 3]
        tcp_h = -(inv(world_T_target) @ tcp)[2, 3]
        if min(tip_h, tcp_h) < 0.02 or abs(tcp[:3, 2] @ plate_n) < 0.5:
            continue
        if not _visible(truth, tcp, world_T_target, opt.target, opt.min_visible):
            continue
        accepted.append(q)
    if len(accepted) < opt.n_views:
        raise RuntimeError(f"planned only {len(accepted)} of {opt.n_views} views in {attempts} attempts")
    with staged_output_dir(out, overwrite) as staging:
        writer = CaptureWriter(staging, opt.target, sizes)
        for i, q in enumerate(accepted):
            cell.place_arm(q)
            images = {n: cell.render(n) for n in CAMERA_NAMES}
            writer.add(f"{i:04d}", base_T_world @ cell.world_T_tcp(), images)
            if progress is not None:
                progress(1)
        writer.write_meta(
            {
                "source": {
                    "kind": "sim",
                    "seed": int(seed),
                    "cell_seed": int(cell_seed),
                    "trial": trial.name,
                    "scale": float(opt.scale),
                }
            }
        )
        base_T_target = base_T_world @ world_T_target
        (staging / "truth.yaml").write_text(
            yaml.safe_dump(
                truth_dict(truth, base_T_target, {"seed": int(seed), "cell_seed": int(cell_seed)}),
                sort_keys=False,
            ),
            encoding="utf-8",
        )
        import cv2

        cv2.imwrite(str(staging / "target.png"), opt.target.image(100, 50))
    cell.close()
    return SimCapture(Path(out), trial.name, truth, base_T_target, len(accepted), attempts)
