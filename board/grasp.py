"""Where the plug sits in the gripper: the nominal grasp of the cell and how a trial's config moves it.

The engine spawns the cable at the TCP's world position plus `gripper_offset` (world frame, unrotated),
with the cable's absolute world orientation given by roll/pitch/yaw. At the home pose the TCP points
straight down, so a deviation of the config from the nominal offset is a known shift of the plug in the
TCP frame. Nominal tip poses are the ones computed in the reference fact sheet (section 1, Grasp).
"""

from __future__ import annotations

import numpy as np

from insertkit.transforms import Mat4, make_T, rot_x, rpy_to_rot, so3_exp

# Plug tip in the TCP frame at the nominal grasp (reference, computed from the engine's sample).
NOMINAL_TCP_P_TIP = {"sfp": (0.0, -0.0207, 0.0541), "sc": (-0.0004, -0.0131, 0.0165)}
# The tip axis leans away from the TCP z axis about TCP x: 20.5 deg (SFP), 26.6 deg (SC).
NOMINAL_TIP_TILT = {"sfp": np.deg2rad(20.5), "sc": np.deg2rad(26.6)}
NOMINAL_OFFSET = {"sfp": (0.0, 0.015385, 0.04245), "sc": (0.0, 0.015385, 0.04045)}
NOMINAL_RPY = (0.4432, -0.4838, 1.3303)
# TCP orientation in the world at the home pose (pointing straight down, base yawed by -pi).
WORLD_R_TCP_HOME = np.diag([-1.0, 1.0, -1.0])


def nominal_tcp_T_tip(plug_type: str) -> Mat4:
    if plug_type not in NOMINAL_TCP_P_TIP:
        raise ValueError(f"plug_type {plug_type!r} is not known; use one of {sorted(NOMINAL_TCP_P_TIP)}")
    return make_T(rot_x(NOMINAL_TIP_TILT[plug_type]), NOMINAL_TCP_P_TIP[plug_type])


def configured_tcp_T_tip(
    plug_type: str,
    gripper_offset_xyz: tuple[float, float, float],
    rpy: tuple[float, float, float] = NOMINAL_RPY,
) -> Mat4:
    """The grasp a trial config asks for: the nominal grasp moved by the config's deviation."""
    tcp_T_tip = nominal_tcp_T_tip(plug_type)
    d_world = np.asarray(gripper_offset_xyz, dtype=float) - np.asarray(NOMINAL_OFFSET[plug_type])
    # The cable origin moves in the world; re-express that shift in the (home) TCP frame.
    d_tcp = WORLD_R_TCP_HOME.T @ d_world
    dR_world = rpy_to_rot(*rpy) @ rpy_to_rot(*NOMINAL_RPY).T
    dR_tcp = WORLD_R_TCP_HOME.T @ dR_world @ WORLD_R_TCP_HOME
    out = tcp_T_tip.copy()
    out[:3, :3] = dR_tcp @ tcp_T_tip[:3, :3]
    out[:3, 3] = dR_tcp @ tcp_T_tip[:3, 3] + d_tcp
    return out


def noisy_tcp_T_tip(
    tcp_T_tip: Mat4, rng: np.random.Generator, pos_sigma: float = 0.002, rot_sigma: float = 0.04
) -> Mat4:
    """Eval-style grasp noise: about 2 mm and 0.04 rad, drawn per axis from a seeded generator.

    Noise is bounded to 2 sigma so a draw never pushes the plug into the fingers.
    """
    dp = np.clip(rng.normal(0.0, pos_sigma / np.sqrt(3), 3), -2 * pos_sigma, 2 * pos_sigma)
    dw = np.clip(rng.normal(0.0, rot_sigma / np.sqrt(3), 3), -2 * rot_sigma, 2 * rot_sigma)
    out = tcp_T_tip.copy()
    out[:3, :3] = tcp_T_tip[:3, :3] @ so3_exp(dw)
    out[:3, 3] = tcp_T_tip[:3, 3] + tcp_T_tip[:3, :3] @ dp
    return out
