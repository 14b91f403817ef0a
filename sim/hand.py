"""The hand as a real cell knows it: the gripper's CAD (F/T body, hand, fingers) as convex parts in the TCP
frame, at the fingers' current positions. What can hide the plug from a wrist camera
(`geometry_ctrl.inhand`); read here from the simulator's model, on a real cell from the hand's CAD."""

from __future__ import annotations

from typing import Any

import mujoco
import numpy as np

from insertkit.geometry_ctrl.inhand import box_vertices, convex_part
from insertkit.transforms import Mat4, inv, make_T


def gripper_occluders(model: mujoco.MjModel, data: mujoco.MjData, world_T_tcp: Mat4) -> list[Any]:
    """Every box or cylinder geom of the gripper and the F/T sensor as a convex part in the TCP frame."""
    tcp_T_world = inv(world_T_tcp)
    parts = []
    for g in range(model.ngeom):
        name = model.geom(g).name
        if not (name.startswith("gripper/") or name.startswith("ft/")):
            continue
        world_T_geom = make_T(data.geom_xmat[g].reshape(3, 3), data.geom_xpos[g])
        size = model.geom_size[g]
        if model.geom_type[g] == mujoco.mjtGeom.mjGEOM_BOX:
            full = 2 * size
        elif model.geom_type[g] == mujoco.mjtGeom.mjGEOM_CYLINDER:
            full = np.array([2 * size[0], 2 * size[0], 2 * size[1]])
        else:
            continue
        parts.append(convex_part(name, box_vertices(full, tcp_T_world @ world_T_geom)))
    return parts
