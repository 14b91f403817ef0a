"""Workcell scenes for the tracker: the plug held at a standoff from a port, wrist views rendered.

This is the only part of tracker/ that talks to the simulator (with ``dataset.py`` and ``diagnose.py``).
The arm is teleported by IK (joint positions set, ``mj_forward``); no physics runs, so a scene costs the
world build (~20 ms) and the renders.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from insertkit.board.config import Trial
from insertkit.calib.camera import CAMERA_NAMES
from insertkit.sim.workcell import Workcell
from insertkit.sim.world import WORLD_T_ROBOT_BASE, WorldOptions
from insertkit.transforms import Mat4, inv, so3_exp, translation


@dataclass(frozen=True)
class Views:
    rgb: dict[str, NDArray[np.uint8]]
    depth: dict[str, NDArray[np.float32]] | None
    world_T_tcp: Mat4


def make_cell(trial: Trial, seed: int, camera_scale: float = 1.0) -> Workcell:
    return Workcell(trial, seed=seed, options=WorldOptions(camera_scale=camera_scale))


def standoff_tcp(cell: Workcell, standoff: float, module: str | None = None, port: str | None = None) -> Mat4:
    """TCP pose with the (true) plug tip on the port axis, ``standoff`` before the mouth."""
    world_T_port = cell.port(module, port).world_T_port
    world_T_tip = world_T_port @ translation(0.0, 0.0, -cell.entrance_depth() - standoff)
    return world_T_tip @ inv(cell.tcp_T_tip_true)


def jittered(world_T_tcp: Mat4, rng: np.random.Generator, pos_sigma: float, rot_sigma: float) -> Mat4:
    """The pose moved by a small random twist (per-axis sigmas in m and rad), in the TCP frame."""
    if pos_sigma <= 0 and rot_sigma <= 0:
        return world_T_tcp.copy()
    d = np.eye(4)
    d[:3, :3] = so3_exp(rng.normal(0.0, rot_sigma, 3))
    d[:3, 3] = rng.normal(0.0, pos_sigma, 3)
    return world_T_tcp @ d


def teleport(cell: Workcell, world_T_tcp: Mat4) -> Mat4:
    """Put the arm at ``world_T_tcp`` by IK from the current joints; returns the pose reached."""
    q = cell.kin.ik(inv(WORLD_T_ROBOT_BASE) @ world_T_tcp, cell.data.qpos[:6].copy())
    cell.place_arm(q)
    return cell.world_T_tcp()


def go_home(cell: Workcell) -> Mat4:
    cell.place_arm(cell.home_q)
    return cell.world_T_tcp()


def render_views(
    cell: Workcell,
    depth: bool = False,
    cameras: tuple[str, ...] = CAMERA_NAMES,
    size: tuple[int, int] | None = None,
) -> Views:
    """RGB (and depth, m along the optical axis) of the wrist cameras; ``size`` = (width, height)."""
    w, h = size if size is not None else (None, None)
    rgb = {c: cell.render(c, w, h) for c in cameras}
    d = {c: cell.render(c, w, h, depth=True).astype(np.float32) for c in cameras} if depth else None
    return Views(rgb, d, cell.world_T_tcp())


__all__ = ["Views", "go_home", "jittered", "make_cell", "render_views", "standoff_tcp", "teleport"]
