"""Names on the AIC task board as ``aic_engine`` uses them: rails, target modules, ports, plugs, cable
types and the robot's home joints, and the rail -> kind / module lookups.
"""

from __future__ import annotations

from typing import Final, Literal

from .exceptions import UnknownNameError

__all__ = [
    "ALL_MODULES",
    "ALL_RAILS",
    "CABLE_TYPES",
    "CABLE_TYPE_FOR_PLUG",
    "HOME_JOINT_NAMES",
    "HOME_JOINT_POSITIONS",
    "MODULE_PORTS",
    "MOUNT_RAILS",
    "NIC_PORTS",
    "NIC_RAILS",
    "PLUG_NAMES",
    "PLUG_TYPES",
    "SC_PORTS",
    "SC_RAILS",
    "TASK_CABLE_TYPES",
    "PlugType",
    "RailKind",
    "module_for_rail",
    "rail_kind",
]

PlugType = Literal["sfp", "sc"]
RailKind = Literal["nic", "sc", "mount"]

NIC_RAILS: Final[tuple[str, ...]] = tuple(f"nic_rail_{i}" for i in range(5))
SC_RAILS: Final[tuple[str, ...]] = ("sc_rail_0", "sc_rail_1")
MOUNT_RAILS: Final[tuple[str, ...]] = (
    "lc_mount_rail_0",
    "sfp_mount_rail_0",
    "sc_mount_rail_0",
    "lc_mount_rail_1",
    "sfp_mount_rail_1",
    "sc_mount_rail_1",
)
ALL_RAILS: Final[tuple[str, ...]] = NIC_RAILS + SC_RAILS + MOUNT_RAILS

NIC_PORTS: Final[tuple[str, ...]] = ("sfp_port_0", "sfp_port_1")
SC_PORTS: Final[tuple[str, ...]] = ("sc_port_base",)
_RAIL_MODULE: Final[dict[str, str]] = {
    **{rail: f"nic_card_mount_{i}" for i, rail in enumerate(NIC_RAILS)},
    **{rail: f"sc_port_{i}" for i, rail in enumerate(SC_RAILS)},
}
_MODULE_RAIL: Final[dict[str, str]] = {m: r for r, m in _RAIL_MODULE.items()}
ALL_MODULES: Final[tuple[str, ...]] = tuple(_RAIL_MODULE.values())
#: Target module -> its port names.
MODULE_PORTS: Final[dict[str, tuple[str, ...]]] = {
    m: (NIC_PORTS if r in NIC_RAILS else SC_PORTS) for r, m in _RAIL_MODULE.items()
}
_MODULE_PLUG: Final[dict[str, str]] = {
    m: ("sfp" if r in NIC_RAILS else "sc") for r, m in _RAIL_MODULE.items()
}

PLUG_TYPES: Final[tuple[str, ...]] = ("sfp", "sc")
#: Plug type -> the plug frame the scorer checks (``<cable>/<plug_name>_link``).
PLUG_NAMES: Final[dict[str, str]] = {"sfp": "sfp_tip", "sc": "sc_tip"}
CABLE_TYPES: Final[tuple[str, ...]] = ("sfp_sc_cable", "sfp_sc_cable_reversed")
#: ``sfp_sc_cable`` has the SFP end at the gripper; the ``_reversed`` variant has the SC end there.
CABLE_TYPE_FOR_PLUG: Final[dict[str, str]] = {"sfp": "sfp_sc_cable", "sc": "sfp_sc_cable_reversed"}
_PLUG_FOR_CABLE_TYPE: Final[dict[str, str]] = {c: p for p, c in CABLE_TYPE_FOR_PLUG.items()}
#: Values of the *task's* ``cable_type`` field (not the scene cable's).
TASK_CABLE_TYPES: Final[tuple[str, ...]] = ("sfp_sc",)

HOME_JOINT_NAMES: Final[tuple[str, ...]] = (
    "shoulder_pan_joint",
    "shoulder_lift_joint",
    "elbow_joint",
    "wrist_1_joint",
    "wrist_2_joint",
    "wrist_3_joint",
)
#: The engine sample's home pose, rad, in :data:`HOME_JOINT_NAMES` order.
HOME_JOINT_POSITIONS: Final[tuple[float, ...]] = (-0.1597, -1.3542, -1.6648, -1.6933, 1.5710, 1.4110)


def rail_kind(rail_name: str) -> RailKind:
    """``"nic"``, ``"sc"`` or ``"mount"``; :class:`UnknownNameError` for any other name."""
    if rail_name in NIC_RAILS:
        return "nic"
    if rail_name in SC_RAILS:
        return "sc"
    if rail_name in MOUNT_RAILS:
        return "mount"
    raise UnknownNameError("rail_name", rail_name, ALL_RAILS)


def module_for_rail(rail_name: str) -> str | None:
    """Target module on a rail (``nic_card_mount_<i>`` / ``sc_port_<i>``); ``None`` for pick (mount) rails."""
    rail_kind(rail_name)
    return _RAIL_MODULE.get(rail_name)
