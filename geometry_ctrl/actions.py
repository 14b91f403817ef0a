"""The last-mile action law as pure functions: a bounded 6-DoF delta of the commanded TCP target,
expressed in the TCP frame of that target, and the limits an executor enforces on requested gains.

An action `a` in [-1, 1]^6 moves the commanded target by `make_T(so3_exp(rot * a[3:]), lin * a[:3])`
on the right (the same law as `sim.env.LastMileEnv`), with `(lin, rot) = action_scale` metres and radians
per step at |a| = 1. Values outside [-1, 1] are clipped, never rejected.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

# The action scale, the gains type and the wrench cap are the policy API's (`insertkit.api`); importing
# them from there keeps this module free of pinocchio. DEFAULT_ACTION_SCALE is re-exported for old callers.
from insertkit.api import DEFAULT_ACTION_SCALE as DEFAULT_ACTION_SCALE
from insertkit.api import MAX_WRENCH, ImpedanceGains
from insertkit.transforms import Mat4, inv, make_T, so3_exp, so3_log

# Upper bounds on requested impedance: stiffer than this and the 500 Hz law loses its margin on the
# apparent TCP mass (mujoco_notes: instability when sqrt(K / m) dt approaches 1).
MAX_STIFFNESS = (3000.0,) * 3 + (200.0,) * 3  # N/m, N m/rad
MAX_DAMPING = (300.0,) * 3 + (20.0,) * 3  # N s/m, N m s/rad


def apply_delta(world_T_cmd: Mat4, action: ArrayLike, action_scale: tuple[float, float]) -> Mat4:
    """The new commanded target after one action (clipped to [-1, 1])."""
    a = np.clip(np.asarray(action, dtype=float).reshape(6), -1.0, 1.0)
    lin, rot = action_scale
    return np.asarray(world_T_cmd, float) @ make_T(so3_exp(rot * a[3:]), lin * a[:3])


def delta_action(
    world_T_cmd: Mat4, world_T_desired: Mat4, action_scale: tuple[float, float]
) -> tuple[NDArray[np.float64], Mat4]:
    """The action that moves the commanded target toward `world_T_desired`, clipped to [-1, 1], and the
    commanded target it actually produces. A policy that plans in world poses uses this to speak the
    action space; an unclipped action reaches the desired pose exactly."""
    cmd = np.asarray(world_T_cmd, float)
    d = inv(cmd) @ np.asarray(world_T_desired, float)
    lin, rot = action_scale
    a = np.concatenate([d[:3, 3] / lin, so3_log(d[:3, :3]) / rot])
    a = np.clip(a, -1.0, 1.0)
    return a, apply_delta(cmd, a, action_scale)


def action_from_targets(
    world_T_cmd_prev: Mat4, world_T_cmd_next: Mat4, action_scale: tuple[float, float]
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """(normalized action, raw TCP-frame delta [m, rad]) between consecutive commanded targets, unclipped
    (demonstrations keep the teacher's real step; |a| > 1 marks a step the action space cannot make)."""
    d = inv(np.asarray(world_T_cmd_prev, float)) @ np.asarray(world_T_cmd_next, float)
    raw = np.concatenate([d[:3, 3], so3_log(d[:3, :3])])
    lin, rot = action_scale
    return raw / np.array([lin] * 3 + [rot] * 3), raw


def clip_gains(gains: ImpedanceGains, wrench_cap: ArrayLike = MAX_WRENCH) -> ImpedanceGains:
    """Requested gains with the per-axis wrench saturation never above the cell's cap (the challenge's
    10 N / 10 N m) and stiffness/damping within what the control loop keeps stable."""
    cap = np.asarray(wrench_cap, dtype=float)
    return ImpedanceGains(
        tuple(np.minimum(gains.stiffness, MAX_STIFFNESS).tolist()),
        tuple(np.minimum(gains.damping, MAX_DAMPING).tolist()),
        tuple(np.minimum(gains.max_wrench, cap).tolist()),
    )
