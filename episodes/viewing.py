"""Where to look from when the tracker does not find the target module at the start pose.

The start pose sees most of the board, but a target near the edge of the board's randomization range
(a NIC card on rail 0, an SC port) can fall outside every wrist view or at its border, where the coarse
detector misses it. The look-around moves the TCP sideways (orientation unchanged, at the start height or
higher, so the plug stays well above the board) until the cameras' common view centre is over where the
target should be: the board pose the tracker found (or the middle of the board's randomization range, if
it found nothing), the target's rail, and the middle of that rail's translation range.

Pure functions of poses and camera models; nothing here reads the simulator.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
from numpy.typing import NDArray

from insertkit.board.limits import (
    BOARD_X_RANGE,
    BOARD_Y_RANGE,
    BOARD_YAW_RANGE,
    BOARD_Z,
    GENERATOR_LIMITS,
)
from insertkit.transforms import Mat4, make_T, rot_z


def nominal_world_T_board() -> Mat4:
    """The middle of the board's randomization range (board/limits.py)."""
    return make_T(
        rot_z(float(np.mean(BOARD_YAW_RANGE))),
        np.array([np.mean(BOARD_X_RANGE), np.mean(BOARD_Y_RANGE), BOARD_Z]),
    )


def expected_port_position(world_T_board: Mat4 | None, module: str, port: str) -> NDArray[np.float64]:
    """World position of `module`/`port` with its module at the middle of its rail (yaw 0), on the given
    board pose (or the nominal one)."""
    from insertkit.tracker.keypoints import board_T_component, parse_module, port_frames

    kind, rail = parse_module(module)
    lim = GENERATOR_LIMITS.nic_rail if kind == "nic_card" else GENERATOR_LIMITS.sc_rail
    t_mid = 0.5 * (lim.min_translation + lim.max_translation)
    wTb = nominal_world_T_board() if world_T_board is None else np.asarray(world_T_board, float)
    return (wTb @ board_T_component(kind, rail, t_mid, 0.0) @ port_frames()[kind][port])[:3, 3].copy()


def view_centre(world_T_tcp: Mat4, cameras: Mapping[str, Any], z: float) -> NDArray[np.float64]:
    """Mean of the points where the cameras' optical axes (through the principal point) meet the
    horizontal plane at world height `z`."""
    pts = []
    for cam in cameras.values():
        wTc = np.asarray(world_T_tcp, float) @ cam.tool_T_cam
        d = wTc[:3, :3] @ np.linalg.solve(cam.K, [cam.cx, cam.cy, 1.0])
        if abs(d[2]) < 1e-6:
            continue
        s = (z - wTc[2, 3]) / d[2]
        if s > 0:
            pts.append(wTc[:3, 3] + s * d)
    return np.mean(pts, axis=0) if pts else np.asarray(world_T_tcp, float)[:3, 3].copy()


def look_poses(
    world_T_tcp: Mat4, cameras: Mapping[str, Any], target: NDArray[np.float64], rises: Sequence[float]
) -> list[Mat4]:
    """One TCP pose per rise (m above `world_T_tcp`): same orientation, moved sideways so the cameras'
    view centre at the target's height is over the target."""
    out = []
    for rise in rises:
        T = np.asarray(world_T_tcp, float).copy()
        T[2, 3] += float(rise)
        c = view_centre(T, cameras, float(target[2]))
        T[:2, 3] += np.asarray(target, float)[:2] - c[:2]
        out.append(T)
    return out
