"""CAD geometry of the task board and its parts, built from the reference dimensions.

Every part is a set of primitives (boxes, and convex meshes where a chamfer matters) in its own
component frame, so the same description feeds the MuJoCo workcell, trimesh meshes and the
tracker's keypoints. Dimensions: ../shared/reference/aic_task_board.md (SI units).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import cast

import numpy as np
import trimesh
from numpy.typing import NDArray

from insertkit.board.depths import ENTRANCE_DEPTH, SC_ENGAGEMENT, SFP_ENGAGEMENT
from insertkit.transforms import Mat4, make_T, rot_z, transform_points, translation

# --- board base and rails (board frame = task_board_base_link) ---------------------------------
BASE_SIZE = (0.300, 0.425, 0.012)  # collision box, top at z = +0.012
BASE_TOP_Z = 0.012
NIC_RAIL_Y = (-0.1745, -0.1345, -0.0945, -0.0545, -0.0145)  # 40 mm pitch
NIC_RAIL_X0 = -0.081418  # mount origin x at translation 0
SC_RAIL_Y = (0.0295, 0.0705)  # 41 mm pitch
SC_RAIL_X0 = -0.075
SC_RAIL_Z = 0.0165  # adapter centre
MOUNT_RAILS = {  # pick-zone rails: (x, y, z) of the mount origin at translation 0
    "lc_mount_rail_0": (0.01, -0.10625, 0.012),
    "sfp_mount_rail_0": (0.055, -0.10625, 0.010),
    "sc_mount_rail_0": (0.100, -0.10625, 0.012),
    "lc_mount_rail_1": (0.01, 0.10625, 0.012),
    "sfp_mount_rail_1": (0.055, 0.10625, 0.010),
    "sc_mount_rail_1": (0.0985, 0.10625, 0.010),
}

# --- SFP cage on the NIC card ------------------------------------------------------------------
SFP_OPENING = (0.01450, 0.00945)  # inner opening, board x by board y
SFP_CAGE_WALL = 0.001
SFP_BACK_WALL = 0.0027  # back wall extends this far past the port frame
SFP_PORT_IN_MOUNT = ((0.010918, -0.01287, 0.1215), (-0.012282, -0.01287, 0.1215))  # port 0, port 1
SFP_PORT_TILT = 0.0126  # rad, port z axis tilted toward board +y
NIC_PCB_THICKNESS = 0.0016

# --- SC duplex port ----------------------------------------------------------------------------
SC_CHANNEL = (0.0097, 0.0081)  # per channel, along the pitch by across
SC_PITCH = 0.0127
SC_DIVIDER = 0.0030
SC_WALL = 0.0012
SC_PORT_BELOW_CENTRE = 0.002  # port base frame sits 2 mm below the adapter centre
SC_ADAPTER_DEPTH = 0.02743

# --- plugs -------------------------------------------------------------------------------------
SFP_MODULE = (0.01375, 0.00845, 0.0473)  # width, height, length
SFP_TIP_SLAB = 0.001
SC_HOUSING = (0.0090, 0.0073, 0.0127)
SC_HOUSING_X = 0.00634
SC_CHAMFER = 0.0010  # 45 deg lead-in
SC_REAR_BODY = (0.025, 0.0101, 0.01255)
SC_REAR_START = 0.01567  # reference: rear body starts this far behind the tip (depth stop)
# In the cell the rear body stops 0.03 mm short of the port base while the touch plate sits below it; here
# the rear body starts 0.3 mm further back so the housings' front faces rest on the plate (the plate is
# the depth stop), which keeps the 1 s touch event physical.
SC_REAR_START_MODEL = SC_REAR_START + 0.0003


@dataclass(frozen=True)
class Box:
    """An axis-aligned box in its component frame, posed by `c_T_box`; `size` is full extents."""

    name: str
    size: tuple[float, float, float]
    c_T_box: Mat4
    role: str = "solid"  # "solid", "contact_plate", "holder", "plug_contact", "visual"
    rgba: tuple[float, float, float, float] = (0.5, 0.5, 0.5, 1.0)


@dataclass(frozen=True)
class ConvexMesh:
    name: str
    vertices: NDArray[np.float64]  # (N, 3) in the component frame; collision uses the convex hull
    role: str = "solid"
    rgba: tuple[float, float, float, float] = (0.5, 0.5, 0.5, 1.0)


Part = Box | ConvexMesh


@dataclass(frozen=True)
class Component:
    """A rigid part with its primitives, named frames and tracker keypoints (component frame)."""

    kind: str
    parts: tuple[Part, ...]
    frames: dict[str, Mat4] = field(default_factory=dict)
    keypoints: dict[str, NDArray[np.float64]] = field(default_factory=dict)

    def mesh(self) -> trimesh.Trimesh:
        """All primitives as one trimesh (for inspection, rendering elsewhere, keypoint checks)."""
        meshes = []
        for part in self.parts:
            if isinstance(part, Box):
                meshes.append(trimesh.creation.box(extents=part.size, transform=part.c_T_box))
            else:
                meshes.append(trimesh.convex.convex_hull(part.vertices))
        return cast(trimesh.Trimesh, trimesh.util.concatenate(meshes))


def _box_between(name: str, lo: tuple[float, float, float], hi: tuple[float, float, float], **kw) -> Box:
    lo_a, hi_a = np.asarray(lo), np.asarray(hi)
    size = cast(tuple[float, float, float], tuple(float(v) for v in hi_a - lo_a))
    return Box(name, size, translation(*((lo_a + hi_a) / 2)), **kw)


def _moved(part: Box, T: Mat4) -> Box:
    return Box(part.name, part.size, T @ part.c_T_box, part.role, part.rgba)


CAGE_RGBA = (0.78, 0.79, 0.80, 1.0)
PCB_RGBA = (0.10, 0.45, 0.18, 1.0)
PLATE_RGBA = (0.85, 0.65, 0.15, 1.0)


def sfp_cage_parts(prefix: str) -> list[Box]:
    """Cage in the port frame (z into the port, x along the 14.5 mm width, floor at z = 0)."""
    w, h = SFP_OPENING
    t = SFP_CAGE_WALL
    z0, z1 = -SFP_ENGAGEMENT, SFP_BACK_WALL
    parts = [
        _box_between(
            f"{prefix}_wall_px", (w / 2, -h / 2 - t, z0), (w / 2 + t, h / 2 + t, z1), rgba=CAGE_RGBA
        ),
        _box_between(
            f"{prefix}_wall_nx", (-w / 2 - t, -h / 2 - t, z0), (-w / 2, h / 2 + t, z1), rgba=CAGE_RGBA
        ),
        _box_between(f"{prefix}_wall_py", (-w / 2, h / 2, z0), (w / 2, h / 2 + t, z1), rgba=CAGE_RGBA),
        _box_between(f"{prefix}_wall_ny", (-w / 2, -h / 2 - t, z0), (w / 2, -h / 2, z1), rgba=CAGE_RGBA),
        _box_between(f"{prefix}_back", (-w / 2, -h / 2, 0.00025), (w / 2, h / 2, z1), rgba=CAGE_RGBA),
        # The touch target covers the +x half of the floor, the non-sensing holder the -x half, so
        # only a plug whose contact half faces +x fires the event (the orientation key of the cell).
        _box_between(
            f"{prefix}_contact",
            (0.0, -h / 2, 0.0),
            (w / 2, h / 2, 0.00025),
            role="contact_plate",
            rgba=PLATE_RGBA,
        ),
        _box_between(f"{prefix}_holder", (-w / 2, -h / 2, 0.0), (0.0, h / 2, 0.00025), rgba=CAGE_RGBA),
    ]
    return parts


def mount_T_sfp_port(port_index: int) -> Mat4:
    """Port frame in the NIC mount frame: z down into the cage, tilted toward board +y."""
    z_axis = np.array([0.0, np.sin(SFP_PORT_TILT), -np.cos(SFP_PORT_TILT)])
    x_axis = np.array([1.0, 0.0, 0.0])
    y_axis = np.cross(z_axis, x_axis)
    return make_T(np.column_stack([x_axis, y_axis, z_axis]), SFP_PORT_IN_MOUNT[port_index])


def nic_card() -> Component:
    """NIC card mount with two SFP cages, in the mount frame (origin on the rail, z up)."""
    parts: list[Part] = [
        _box_between("mount_block", (-0.035, -0.03, 0.0), (0.035, 0.005, 0.012), rgba=(0.2, 0.2, 0.22, 1)),
    ]
    frames: dict[str, Mat4] = {}
    keypoints: dict[str, NDArray[np.float64]] = {}
    pcb_y = SFP_PORT_IN_MOUNT[0][1] - SFP_OPENING[1] / 2 - SFP_CAGE_WALL - NIC_PCB_THICKNESS / 2
    cage_bottom = SFP_PORT_IN_MOUNT[0][2] - SFP_BACK_WALL - 0.0005
    parts.append(
        _box_between(
            "pcb",
            (-0.0345, pcb_y - NIC_PCB_THICKNESS / 2, 0.012),
            (0.0345, pcb_y + NIC_PCB_THICKNESS / 2, cage_bottom),
            rgba=PCB_RGBA,
        )
    )
    for i in (0, 1):
        m_T_p = mount_T_sfp_port(i)
        parts.extend(_moved(b, m_T_p) for b in sfp_cage_parts(f"sfp_port_{i}"))
        frames[f"sfp_port_{i}"] = m_T_p
        frames[f"sfp_port_{i}_mouth"] = m_T_p @ translation(0, 0, -SFP_ENGAGEMENT)
        w, h = SFP_OPENING
        mouth = [(sx * w / 2, sy * h / 2, -SFP_ENGAGEMENT) for sx in (1, -1) for sy in (1, -1)]
        outer = [
            (sx * (w / 2 + SFP_CAGE_WALL), sy * (h / 2 + SFP_CAGE_WALL), -SFP_ENGAGEMENT)
            for sx in (1, -1)
            for sy in (1, -1)
        ]
        keypoints[f"sfp_port_{i}_mouth"] = transform_points(m_T_p, mouth)
        keypoints[f"sfp_port_{i}_cage"] = transform_points(m_T_p, outer)
    keypoints["card_edge"] = np.array(
        [[sx * 0.0345, pcb_y, cage_bottom] for sx in (1, -1)]
        + [[sx * 0.0345, pcb_y, 0.012] for sx in (1, -1)]
    )
    return Component("nic_card", tuple(parts), frames, keypoints)


def sc_port() -> Component:
    """SC duplex adapter in its port-base frame (z down into the channels, x along the pitch)."""
    cw, ch = SC_CHANNEL
    t = SC_WALL
    z0 = -SC_ENGAGEMENT
    z_bottom = SC_ADAPTER_DEPTH - SC_ENGAGEMENT
    outer_x = SC_PITCH / 2 + cw / 2 + t
    rgba = (0.15, 0.35, 0.75, 1.0)
    parts: list[Part] = [
        _box_between("wall_px", (outer_x - t, -ch / 2 - t, z0), (outer_x, ch / 2 + t, 0.0), rgba=rgba),
        _box_between("wall_nx", (-outer_x, -ch / 2 - t, z0), (-outer_x + t, ch / 2 + t, 0.0), rgba=rgba),
        _box_between("wall_py", (-outer_x, ch / 2, z0), (outer_x, ch / 2 + t, 0.0), rgba=rgba),
        _box_between("wall_ny", (-outer_x, -ch / 2 - t, z0), (outer_x, -ch / 2, 0.0), rgba=rgba),
        _box_between("divider", (-SC_DIVIDER / 2, -ch / 2, z0), (SC_DIVIDER / 2, ch / 2, 0.0), rgba=rgba),
        _box_between(
            "contact",
            (-outer_x + t, -ch / 2, 0.0),
            (outer_x - t, ch / 2, 0.0029),
            role="contact_plate",
            rgba=PLATE_RGBA,
        ),
        _box_between("body", (-outer_x, -ch / 2 - t, 0.0029), (outer_x, ch / 2 + t, z_bottom), rgba=rgba),
        # Flange ears along the pitch direction, flush with the top face.
        _box_between("ear_p", (outer_x, -0.004, z0), (0.018, 0.004, z0 + 0.0015), rgba=rgba),
        _box_between("ear_n", (-0.018, -0.004, z0), (-outer_x, 0.004, z0 + 0.0015), rgba=rgba),
    ]
    frames = {"sc_port_base": np.eye(4), "sc_port_base_mouth": translation(0, 0, z0)}
    mouth = []
    for cx in (SC_PITCH / 2, -SC_PITCH / 2):
        mouth += [(cx + sx * cw / 2, sy * ch / 2, z0) for sx in (1, -1) for sy in (1, -1)]
    outer = [(sx * outer_x, sy * (ch / 2 + t), z0) for sx in (1, -1) for sy in (1, -1)]
    keypoints = {"sc_port_base_mouth": np.array(mouth), "sc_port_outer": np.array(outer)}
    return Component("sc_port", tuple(parts), frames, keypoints)


def board_base() -> Component:
    sx, sy, sz = BASE_SIZE
    parts = [_box_between("base", (-sx / 2, -sy / 2, 0.0), (sx / 2, sy / 2, sz), rgba=(0.30, 0.31, 0.33, 1))]
    rails = [(f"nic_rail_{i}", y, (-0.135, -0.02)) for i, y in enumerate(NIC_RAIL_Y)]
    rails += [(f"sc_rail_{i}", y, (-0.14, -0.01)) for i, y in enumerate(SC_RAIL_Y)]
    for name, y, (x0, x1) in rails:  # painted rail strips, visual only
        parts.append(
            _box_between(
                name,
                (x0, y - 0.004, sz),
                (x1, y + 0.004, sz + 0.0005),
                role="visual",
                rgba=(0.6, 0.6, 0.62, 1),
            )
        )
    corners = np.array([[cx * sx / 2, cy * sy / 2, sz] for cx in (1, -1) for cy in (1, -1)])
    return Component("board_base", tuple(parts), {}, {"board_corners": corners})


def mount_fixture(rail: str) -> Component:
    """A pick-zone fixture (not a target): a small block so the board looks cluttered as in eval."""
    size = {"lc": (0.02, 0.012, 0.015), "sfp": (0.025, 0.016, 0.02), "sc": (0.03, 0.016, 0.018)}[
        rail.split("_")[0]
    ]
    part = _box_between(
        "block",
        (-size[0] / 2, -size[1] / 2, 0.0),
        (size[0] / 2, size[1] / 2, size[2]),
        rgba=(0.55, 0.5, 0.45, 1),
    )
    return Component("mount_fixture", (part,))


# --- placements on the board -------------------------------------------------------------------


def board_T_nic_mount(rail_index: int, translation_m: float, yaw: float) -> Mat4:
    return make_T(rot_z(yaw), (NIC_RAIL_X0 + translation_m, NIC_RAIL_Y[rail_index], BASE_TOP_Z))


def board_T_sc_port(rail_index: int, translation_m: float, yaw: float) -> Mat4:
    """SC port base frame in the board frame: z down, x along board y (the channel pitch)."""
    R = rot_z(yaw) @ np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])
    return make_T(R, (SC_RAIL_X0 + translation_m, SC_RAIL_Y[rail_index], SC_RAIL_Z - SC_PORT_BELOW_CENTRE))


def board_T_mount_fixture(rail: str, translation_m: float, yaw: float) -> Mat4:
    x, y, z = MOUNT_RAILS[rail]
    return make_T(rot_z(yaw), (x, y + translation_m, z))


# --- plugs: tip frame at the front face, z forward ---------------------------------------------


def _chamfered_box(size: tuple[float, float, float], chamfer: float, front_z: float) -> NDArray[np.float64]:
    """Vertices of a box whose front (+z) edges carry a 45 deg chamfer; front face at `front_z`."""
    w, h, length = size
    back_z = front_z - length
    verts = [(sx * w / 2, sy * h / 2, back_z) for sx in (1, -1) for sy in (1, -1)]
    verts += [(sx * w / 2, sy * h / 2, front_z - chamfer) for sx in (1, -1) for sy in (1, -1)]
    verts += [(sx * (w / 2 - chamfer), sy * (h / 2 - chamfer), front_z) for sx in (1, -1) for sy in (1, -1)]
    return np.array(verts)


def sfp_module() -> Component:
    w, h, length = SFP_MODULE
    s = SFP_TIP_SLAB
    body = (0.62, 0.63, 0.66, 1.0)
    parts: list[Part] = [
        # Only the +x half of the front slab senses, as in the cell (commit #227 keys the orientation).
        _box_between(
            "tip_contact", (0.0, -h / 2, -s), (w / 2, h / 2, 0.0), role="plug_contact", rgba=PLATE_RGBA
        ),
        _box_between("tip_noncontact", (-w / 2, -h / 2, -s), (0.0, h / 2, 0.0), rgba=body),
        _box_between("body", (-w / 2, -h / 2, -s - length), (w / 2, h / 2, -s), rgba=body),
        _box_between(
            "boot", (-0.004, -0.003, -s - length - 0.02), (0.004, 0.003, -s - length), rgba=(0.1, 0.1, 0.1, 1)
        ),
    ]
    frames = {"tip": np.eye(4)}
    kp = np.array(
        [[sx * w / 2, sy * h / 2, 0.0] for sx in (1, -1) for sy in (1, -1)]
        + [[sx * w / 2, sy * h / 2, -0.02] for sx in (1, -1) for sy in (1, -1)]
    )
    return Component("sfp_module", tuple(parts), frames, {"plug_corners": kp})


def sc_plug() -> Component:
    rgba = (0.2, 0.45, 0.85, 1.0)
    parts: list[Part] = []
    # The housings run back to the rear body: nothing bridges them over the port's divider.
    housing = (SC_HOUSING[0], SC_HOUSING[1], SC_REAR_START_MODEL)
    for i, sx in enumerate((1, -1)):
        verts = _chamfered_box(housing, SC_CHAMFER, 0.0) + np.array([sx * SC_HOUSING_X, 0.0, 0.0])
        parts.append(ConvexMesh(f"housing_{i}", verts, role="plug_contact", rgba=rgba))
    rw, rh, rl = SC_REAR_BODY
    z_rear = -SC_REAR_START_MODEL
    parts.append(
        _box_between(
            "rear_body", (-rw / 2, -rh / 2, z_rear - rl), (rw / 2, rh / 2, z_rear), rgba=(0.15, 0.3, 0.7, 1)
        )
    )
    parts.append(
        _box_between(
            "boot", (-0.004, -0.003, z_rear - rl - 0.02), (0.004, 0.003, z_rear - rl), rgba=(0.1, 0.1, 0.1, 1)
        )
    )
    w, h, _ = SC_HOUSING
    kp = []
    for cx in (SC_HOUSING_X, -SC_HOUSING_X):
        kp += [[cx + sx * w / 2, sy * h / 2, -SC_CHAMFER] for sx in (1, -1) for sy in (1, -1)]
    return Component("sc_plug", tuple(parts), {"tip": np.eye(4)}, {"plug_corners": np.array(kp)})


def plug(plug_type: str) -> Component:
    if plug_type == "sfp":
        return sfp_module()
    if plug_type == "sc":
        return sc_plug()
    raise ValueError(f"plug_type {plug_type!r} is not known; use 'sfp' or 'sc'")


__all__ = [
    "ENTRANCE_DEPTH",
    "Box",
    "Component",
    "ConvexMesh",
    "board_T_mount_fixture",
    "board_T_nic_mount",
    "board_T_sc_port",
    "board_base",
    "mount_T_sfp_port",
    "nic_card",
    "plug",
    "sc_plug",
    "sc_port",
    "sfp_module",
]
