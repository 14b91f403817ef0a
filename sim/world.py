"""Build the MuJoCo workcell (MJCF text) from a trial: UR5e, F/T sensor, Hand-E-like gripper with the
plug held at the trial's grasp, three wrist cameras, the task board and its components.

Contact and solver settings follow ../shared/reference/mujoco_notes.md: 1 ms step, implicitfast, Newton,
elliptic cone with impratio 10, solref 0.004 1, solimp 0.95 0.99 0.0001 0.5 2, friction 0.3, margin 0.

One idea in one file (about 420 lines): the MJCF of one workcell, built from one trial; the pieces only make
sense assembled.
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from typing import Protocol, TypedDict

import numpy as np
from numpy.typing import ArrayLike

from insertkit.board import cad
from insertkit.board.config import HOME_JOINT_NAMES, NIC_RAILS, SC_RAILS, Trial
from insertkit.calib.camera import CAMERA_NAMES, FOVY_DEG, CameraModel, nominal_rig
from insertkit.calib.global_camera import GLOBAL_CAMERA, SIDE_CAMERA  # noqa: F401 (the render name, re-exported)
from insertkit.sim.assets import ur5e_mjcf_path
from insertkit.transforms import Mat4, make_T, rot_to_quat_wxyz, rot_z, translation

JOINT_NAMES = HOME_JOINT_NAMES  # the arm's joints, in the engine's order
TORQUE_LIMITS = (150.0, 150.0, 150.0, 28.0, 28.0, 28.0)  # N m, Menagerie force ranges
WORLD_T_ROBOT_BASE = make_T(rot_z(-np.pi), (-0.2, 0.2, 1.14))  # reference: UR5e base_link pose
TABLE_TOP_Z = 1.14
# Menagerie's `base` body is the ROS base_link once its own quat (0 0 0 -1) is removed: with it the
# reference's home TCP (base_link -0.371, 0.195, 0.329) comes out mirrored. The workcell places the body
# at the reference base pose directly, and pinocchio (which drops root poses anyway) agrees.
BASE_LINK_T_MENAGERIE_BASE = np.eye(4)
# Menagerie wrist_3_link -> attachment_site (= tool0 flange).
WRIST3_T_FLANGE = make_T(np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]]), (0.0, 0.1, 0.0))
FT_THICKNESS = 0.0245  # ati/base -> ati/tool_link
FLANGE_T_TCP = translation(0.0, 0.0, 0.1965)  # tool0 + 24.5 mm F/T + 172 mm Hand-E to the TCP
GRIPPER_MASS = 1.0
FT_MASS = 0.3
PLUG_MASS = {"sfp": 0.02, "sc": 0.04}
GRASP_HALF_WIDTH = {"sfp": 0.004, "sc": 0.0125}  # half width of the plug part the fingers hold

# Collision filtering: robot geoms never collide with each other, everything else collides with all.
ROBOT_CONTYPE, ROBOT_CONAFFINITY = 2, 1
WORLD_CONTYPE, WORLD_CONAFFINITY = 1, 3


@dataclass(frozen=True)
class WorldOptions:
    camera_scale: float = 1.0  # 1.0 renders the cameras' full 1152 x 1024
    timestep: float = 0.001
    joint_damping: float = 0.2
    overview_size: tuple[int, int] = (640, 480)
    # The arm's detailed meshes (30 MB of OBJ) cost ~0.7 s to compile and ~25 ms a rendered view; the wrist
    # cameras do not see the arm, so by default its collision capsules stand in for them.
    arm_meshes: bool = False
    # Things other layers add to the cell (a calibration target, distractors, lights): each is called with
    # the MJCF <worldbody> and <asset> elements after the board is built. Keep them picklable (top-level
    # functions or dataclass instances) so parallel episode workers can rebuild the world.
    extras: tuple[WorldExtra, ...] = ()


class WorldExtra(Protocol):
    def __call__(self, worldbody: ET.Element, asset: ET.Element) -> None: ...


@dataclass(frozen=True)
class PortInfo:
    module: str
    port: str
    plug_type: str
    world_T_port: Mat4
    contact_geom: str


@dataclass(frozen=True)
class WorldSpec:
    xml: str
    plug_type: str
    tcp_T_tip: Mat4
    cameras: dict[str, CameraModel]
    ports: dict[tuple[str, str], PortInfo] = field(default_factory=dict)


def _fmt(values: ArrayLike) -> str:
    return " ".join(f"{float(v):.9g}" for v in np.ravel(values))


class _PoseAttrs(TypedDict):
    pos: str
    quat: str


class _ContactAttrs(TypedDict):
    contype: str
    conaffinity: str
    group: str


def _child(parent: ET.Element, path: str) -> ET.Element:
    """`parent.find(path)` where the UR5e MJCF always has it."""
    found = parent.find(path)
    assert found is not None, path
    return found


def _pose_attrs(T: Mat4) -> _PoseAttrs:
    return {"pos": _fmt(T[:3, 3]), "quat": _fmt(rot_to_quat_wxyz(T[:3, :3]))}


def _add_part(body: ET.Element, part: cad.Part, prefix: str, robot: bool, meshes: ET.Element) -> None:
    collide = part.role != "visual"
    contype, conaff = (ROBOT_CONTYPE, ROBOT_CONAFFINITY) if robot else (WORLD_CONTYPE, WORLD_CONAFFINITY)
    attrs = {
        "name": f"{prefix}/{part.name}",
        "rgba": _fmt(part.rgba),
        "group": "1" if robot else "0",
        "contype": str(contype if collide else 0),
        "conaffinity": str(conaff if collide else 0),
    }
    if isinstance(part, cad.Box):
        attrs.update(type="box", size=_fmt(np.asarray(part.size) / 2), **_pose_attrs(part.c_T_box))
    else:
        mesh_name = f"{prefix}/{part.name}_mesh"
        ET.SubElement(meshes, "mesh", name=mesh_name, vertex=_fmt(part.vertices))
        attrs.update(type="mesh", mesh=mesh_name)
    ET.SubElement(body, "geom", attrs)


def _add_component(
    parent: ET.Element,
    name: str,
    comp: cad.Component,
    parent_T_comp: Mat4,
    meshes: ET.Element,
    robot: bool = False,
    mass: float | None = None,
) -> ET.Element:
    body = ET.SubElement(parent, "body", name=name, **_pose_attrs(parent_T_comp))
    if mass is not None:
        ET.SubElement(body, "inertial", pos="0 0 -0.02", mass=f"{mass}", diaginertia="2e-6 2e-6 1e-6")
    for part in comp.parts:
        _add_part(body, part, name, robot, meshes)
    for frame_name, T in comp.frames.items():
        ET.SubElement(body, "site", name=f"{name}/{frame_name}", size="0.001", group="4", **_pose_attrs(T))
    return body


def _gripper(flange: ET.Element, plug_type: str, tcp_T_tip: Mat4, meshes: ET.Element) -> None:
    """F/T sensor body (measured load: gripper + plug), Hand-E-like body and colliding fingers, plug."""
    ft = ET.SubElement(flange, "body", name="ft_sensor", pos="0 0 0")
    ET.SubElement(
        ft, "inertial", pos=f"0 0 {FT_THICKNESS / 2}", mass=f"{FT_MASS}", diaginertia="1.5e-4 1.5e-4 2.5e-4"
    )
    ET.SubElement(ft, "site", name="ft_site", pos="0 0 0", size="0.002", group="4")
    robot: _ContactAttrs = {
        "contype": str(ROBOT_CONTYPE),
        "conaffinity": str(ROBOT_CONAFFINITY),
        "group": "1",
    }
    ET.SubElement(
        ft,
        "geom",
        name="ft/body",
        type="cylinder",
        size=f"0.0375 {FT_THICKNESS / 2}",
        pos=f"0 0 {FT_THICKNESS / 2}",
        rgba="0.25 0.25 0.27 1",
        **robot,
    )
    grip = ET.SubElement(ft, "body", name="gripper", pos=f"0 0 {FT_THICKNESS}")
    ET.SubElement(
        grip, "inertial", pos="0 0 0.07", mass=f"{GRIPPER_MASS}", diaginertia="2.5e-3 2.5e-3 1.2e-3"
    )
    ET.SubElement(
        grip,
        "geom",
        name="gripper/body",
        type="box",
        size="0.036 0.03 0.0475",
        pos="0 0 0.0475",
        rgba="0.12 0.12 0.13 1",
        **robot,
    )
    # Fingers close along the TCP x axis on the part of the plug at the TCP (the SFP boot, the SC rear
    # body); their pads stop 2 mm short of the TCP so the tilted grasp keeps them off the port at depth.
    tcp_z = FLANGE_T_TCP[2, 3] - FT_THICKNESS
    pad_x = GRASP_HALF_WIDTH[plug_type] + 0.004
    for side, sx in (("left", 1.0), ("right", -1.0)):
        ET.SubElement(
            grip,
            "geom",
            name=f"gripper/finger_{side}",
            type="box",
            size="0.004 0.006 0.0215",
            pos=f"{sx * pad_x} 0 {tcp_z - 0.002 - 0.0215}",
            rgba="0.55 0.55 0.58 1",
            **robot,
        )
        ET.SubElement(
            grip,
            "geom",
            name=f"gripper/finger_root_{side}",
            type="box",
            size="0.006 0.011 0.0125",
            pos=f"{sx * (pad_x + 0.002)} 0 {tcp_z - 0.045 - 0.0125}",
            rgba="0.4 0.4 0.42 1",
            **robot,
        )
    ET.SubElement(grip, "site", name="tcp", pos=f"0 0 {tcp_z}", size="0.002", group="4")
    comp = cad.plug(plug_type)
    grip_T_tip = translation(0, 0, tcp_z) @ tcp_T_tip
    body = _add_component(grip, "plug", comp, grip_T_tip, meshes, robot=False, mass=PLUG_MASS[plug_type])
    body.set("childclass", "plug")


def _cameras(wrist3: ET.Element, cameras: dict[str, CameraModel]) -> None:
    opt_R_mj = np.diag([1.0, -1.0, -1.0])  # MuJoCo cameras look along -z with y up
    for name, cam in cameras.items():
        T = WRIST3_T_FLANGE @ FLANGE_T_TCP @ cam.tool_T_cam
        T = T.copy()
        T[:3, :3] = T[:3, :3] @ opt_R_mj
        ET.SubElement(wrist3, "camera", name=name, fovy=f"{FOVY_DEG}", **_pose_attrs(T))
        # A camera housing, visual only, so the views look like a camera mount from outside.
        house = T @ translation(0, 0, 0.02)
        ET.SubElement(
            wrist3,
            "geom",
            name=f"camera/{name}",
            type="box",
            size="0.015 0.015 0.02",
            contype="0",
            conaffinity="0",
            group="2",
            rgba="0.15 0.15 0.15 1",
            **_pose_attrs(house),
        )


def _board(world: ET.Element, trial: Trial, meshes: ET.Element) -> dict[tuple[str, str], PortInfo]:
    world_T_board = trial.board.pose.to_matrix()
    board = _add_component(world, "task_board", cad.board_base(), world_T_board, meshes)
    ports: dict[tuple[str, str], PortInfo] = {}
    nic, sc = cad.nic_card(), cad.sc_port()
    for rail_name, ent in trial.board.rails.items():
        if not ent.present:
            continue
        if rail_name in NIC_RAILS:
            i = NIC_RAILS.index(rail_name)
            module = f"nic_card_mount_{i}"
            b_T_m = cad.board_T_nic_mount(i, ent.translation, ent.yaw)
            _add_component(board, module, nic, b_T_m, meshes)
            for p in ("sfp_port_0", "sfp_port_1"):
                ports[(module, p)] = PortInfo(
                    module, p, "sfp", world_T_board @ b_T_m @ nic.frames[p], f"{module}/{p}_contact"
                )
        elif rail_name in SC_RAILS:
            i = SC_RAILS.index(rail_name)
            module = f"sc_port_{i}"
            b_T_p = cad.board_T_sc_port(i, ent.translation, ent.yaw)
            _add_component(board, module, sc, b_T_p, meshes)
            ports[(module, "sc_port_base")] = PortInfo(
                module, "sc_port_base", "sc", world_T_board @ b_T_p, f"{module}/contact"
            )
        else:
            b_T_f = cad.board_T_mount_fixture(rail_name, ent.translation, ent.yaw)
            _add_component(board, rail_name.replace("_rail", ""), cad.mount_fixture(rail_name), b_T_f, meshes)
    return ports


def _enclosure(world: ET.Element) -> None:
    attrs: _ContactAttrs = {
        "contype": str(WORLD_CONTYPE),
        "conaffinity": str(WORLD_CONAFFINITY),
        "group": "0",
    }
    ET.SubElement(
        world,
        "geom",
        name="enclosure/floor",
        type="box",
        size="0.75 0.75 0.02",
        pos=f"0 0 {TABLE_TOP_Z - 0.02}",
        material="floor",
        **attrs,
    )
    for name, pos, size in (
        ("px", (0.73, 0, 0.3), (0.02, 0.75, 0.3)),
        ("nx", (-0.73, 0, 0.3), (0.02, 0.75, 0.3)),
        ("py", (0, 0.73, 0.3), (0.75, 0.02, 0.3)),
        ("ny", (0, -0.73, 0.3), (0.75, 0.02, 0.3)),
    ):
        ET.SubElement(
            world,
            "geom",
            name=f"enclosure/wall_{name}",
            type="box",
            size=_fmt(size),
            pos=_fmt(np.add(pos, (0, 0, TABLE_TOP_Z))),
            rgba="0.8 0.82 0.85 0.3",
            **attrs,
        )


def _drop_arm_meshes(root: ET.Element, asset: ET.Element) -> None:
    for mesh in asset.findall("mesh"):
        asset.remove(mesh)
    for body in root.iter("body"):
        for geom in body.findall("geom"):
            if geom.get("class") == "visual":
                body.remove(geom)
            elif geom.get("class") in ("collision", "eef_collision"):
                geom.set("group", "2")
                geom.set("rgba", "0.62 0.72 0.8 1")


def build_world(trial: Trial, tcp_T_tip: Mat4, options: WorldOptions | None = None) -> WorldSpec:
    """MJCF text of the workcell for one trial, with the plug held at `tcp_T_tip` (already noisy)."""
    options = options or WorldOptions()
    plug_type = trial.task.plug_type
    ur5e = ur5e_mjcf_path()
    root = ET.parse(ur5e).getroot()
    root.set("model", "insertkit_workcell")
    _child(root, "compiler").set("meshdir", str(ur5e.parent / "assets"))
    for tag in ("actuator", "keyframe", "option"):
        for el in root.findall(tag):
            root.remove(el)
    ET.SubElement(
        root,
        "option",
        timestep=f"{options.timestep}",
        integrator="implicitfast",
        solver="Newton",
        cone="elliptic",
        impratio="10",
    )
    visual = ET.SubElement(root, "visual")
    w, h = (
        nominal_rig(options.camera_scale)["center"].width,
        nominal_rig(options.camera_scale)["center"].height,
    )
    ow, oh = options.overview_size
    # At least 1024 px: room for the global camera's zoomed views (`GlobalView`, zoom 3 at 224 px: 672).
    ET.SubElement(visual, "global", offwidth=str(max(w, ow, 1024)), offheight=str(max(h, oh, 1024)))
    ET.SubElement(visual, "quality", shadowsize="0", offsamples="0")
    ET.SubElement(
        visual, "headlight", ambient="0.35 0.35 0.35", diffuse="0.5 0.5 0.5", specular="0.1 0.1 0.1"
    )

    default = _child(root, "default")
    ET.SubElement(
        default,
        "geom",
        solref="0.004 1",
        solimp="0.95 0.99 0.0001 0.5 2",
        friction="0.3 0.005 0.0001",
        margin="0",
    )
    ur_default = _child(default, "default")
    _child(ur_default, "joint").set("damping", f"{options.joint_damping}")
    # Arm collision capsules belong to the robot for contact filtering and off-limit checks.
    for cls in ur_default.iter("default"):
        if cls.get("class") == "collision":
            _child(cls, "geom").set("contype", str(ROBOT_CONTYPE))
            _child(cls, "geom").set("conaffinity", str(ROBOT_CONAFFINITY))
    plug_default = ET.SubElement(default, "default", {"class": "plug"})
    ET.SubElement(plug_default, "geom", contype=str(WORLD_CONTYPE), conaffinity=str(WORLD_CONAFFINITY))

    asset = _child(root, "asset")
    if not options.arm_meshes:
        _drop_arm_meshes(root, asset)
    ET.SubElement(
        asset,
        "texture",
        name="floor_tex",
        type="2d",
        builtin="checker",
        rgb1="0.42 0.43 0.45",
        rgb2="0.36 0.37 0.39",
        width="256",
        height="256",
    )
    ET.SubElement(asset, "material", name="floor", texture="floor_tex", texrepeat="8 8")

    world = _child(root, "worldbody")
    for light in world.findall("light"):
        world.remove(light)
    ET.SubElement(
        world,
        "light",
        name="key",
        pos="0.3 -0.3 2.4",
        dir="-0.2 0.2 -1",
        directional="true",
        castshadow="false",
        diffuse="0.55 0.55 0.55",
    )
    ET.SubElement(
        world,
        "light",
        name="fill",
        pos="-0.5 0.5 2.2",
        dir="0.3 -0.3 -1",
        directional="true",
        castshadow="false",
        diffuse="0.3 0.3 0.3",
    )
    ET.SubElement(
        world,
        "camera",
        name="overview",
        pos="0.6 -0.55 1.75",
        xyaxes="0.673 0.740 0 -0.440 0.400 0.804",
        fovy="45",
    )
    # The global observer (HIL-SERL's third camera): fixed in the cell, a side view of the whole board
    # range (BOARD_X_RANGE x BOARD_Y_RANGE), looking across it from -y and slightly down.
    ET.SubElement(world, "camera", **SIDE_CAMERA.mjcf_attributes())
    base = _child(world, "body")
    world.remove(base)
    base.set("quat", "1 0 0 0")
    mount = ET.SubElement(world, "body", name="base_link", **_pose_attrs(WORLD_T_ROBOT_BASE))
    mount.append(base)
    wrist3 = next(b for b in root.iter("body") if b.get("name") == "wrist_3_link")
    flange = ET.SubElement(wrist3, "body", name="flange", **_pose_attrs(WRIST3_T_FLANGE))
    meshes = asset
    cameras = nominal_rig(options.camera_scale)
    _gripper(flange, plug_type, tcp_T_tip, meshes)
    _cameras(wrist3, cameras)
    _enclosure(world)
    ports = _board(world, trial, meshes)
    for extra in options.extras:
        extra(world, asset)

    actuator = ET.SubElement(root, "actuator")
    for joint, limit in zip(JOINT_NAMES, TORQUE_LIMITS, strict=True):
        ET.SubElement(
            actuator, "motor", name=joint.replace("_joint", ""), joint=joint, ctrlrange=f"{-limit} {limit}"
        )
    sensor = ET.SubElement(root, "sensor")
    ET.SubElement(sensor, "force", name="ft_force", site="ft_site")
    ET.SubElement(sensor, "torque", name="ft_torque", site="ft_site")
    xml = ET.tostring(root, encoding="unicode")
    return WorldSpec(xml=xml, plug_type=plug_type, tcp_T_tip=tcp_T_tip, cameras=cameras, ports=ports)


CAMERAS = CAMERA_NAMES
