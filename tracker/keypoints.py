"""The tracker's keypoint catalogue: which points a detector reports and where they sit on the CAD.

A *keypoint type* is one detector channel (one name, e.g. ``nic_card/sfp_port_0_mouth/2``). Types carry
identity per component **kind**, never per rail: every NIC card shows the same 20 types, and the tracker
works out which rail a detected card stands on. Each type has one model point per component instance
(:attr:`KeypointType.model`, in the component frame); board features that repeat on every rail (the rail
end corners) have one model point per rail.

Component kinds and their frames (``board/cad.py``):

* ``board``: the board base frame (``task_board_base_link``); corners of the top face (unique per corner)
  and the corners of the rail stripes' ends (one model point per rail, NIC and SC rails alike: a stripe end
  looks the same on every rail; the stripes are drawn for every rail, present or not).
* ``nic_card``: the NIC mount frame, placed by ``cad.board_T_nic_mount(rail, t, yaw)``.
* ``sc_port``: the SC port base frame, placed by ``cad.board_T_sc_port(rail, t, yaw)``.

The heights of all keypoints above the board top do not depend on the board's x, y, yaw or on the rail
offsets (every placement is a translation in the board plane and a yaw), which the association uses.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cache
from typing import cast

import numpy as np
from numpy.typing import NDArray

from insertkit.board import cad
from insertkit.board.config import MODULE_PORTS, NIC_RAILS, SC_RAILS
from insertkit.transforms import Mat4

COMPONENT_KINDS = ("board", "nic_card", "sc_port")
#: Rails per placeable component kind, in rail order (index = rail index).
KIND_RAILS = {"nic_card": NIC_RAILS, "sc_port": SC_RAILS}
#: Module name for a component kind on rail ``i``.
MODULE_PREFIX = {"nic_card": "nic_card_mount_", "sc_port": "sc_port_"}
#: Port frames of each kind, in the component frame.
PORT_NAMES = {"nic_card": MODULE_PORTS["nic_card_mount_0"], "sc_port": MODULE_PORTS["sc_port_0"]}


@dataclass(frozen=True)
class KeypointType:
    """One detector channel: a named CAD point of one component kind."""

    index: int  # channel index in :data:`CATALOG`
    name: str
    kind: str  # component kind
    model: NDArray[np.float64]  # (M, 3) model points in the component frame (M > 1: repeats per rail)


def module_name(kind: str, rail: int) -> str:
    return f"{MODULE_PREFIX[kind]}{rail}"


def parse_module(module: str) -> tuple[str, int]:
    """``nic_card_mount_3`` -> ("nic_card", 3); raises ValueError for anything else."""
    for kind, prefix in MODULE_PREFIX.items():
        if module.startswith(prefix) and module[len(prefix) :].isdigit():
            rail = int(module[len(prefix) :])
            if rail < len(KIND_RAILS[kind]):
                return kind, rail
    raise ValueError(module)


def _rail_end_points() -> dict[str, NDArray[np.float64]]:
    """Corners of each rail stripe's two ends, from the board's CAD parts (top face of the stripe)."""
    parts = {p.name: p for p in cad.board_base().parts}
    out: dict[str, list[NDArray[np.float64]]] = {}
    for kind, n in (("nic", len(cad.NIC_RAIL_Y)), ("sc", len(cad.SC_RAIL_Y))):
        for i in range(n):
            box = cast(cad.Box, parts[f"{kind}_rail_{i}"])  # rails are boxes
            c = box.c_T_box[:3, 3]
            sx, sy, sz = box.size
            top = c[2] + sz / 2
            for end, x in (("far", c[0] - sx / 2), ("near", c[0] + sx / 2)):
                for side, y in (("neg", c[1] - sy / 2), ("pos", c[1] + sy / 2)):
                    out.setdefault(f"rail_{end}_{side}", []).append(np.array([x, y, top]))
    return {k: np.array(v) for k, v in out.items()}


@cache
def catalog() -> tuple[KeypointType, ...]:
    """All keypoint types, in a fixed order (the learned detector's channel order)."""
    entries: list[tuple[str, str, NDArray[np.float64]]] = []
    base = cad.board_base()
    for j, p in enumerate(base.keypoints["board_corners"]):
        entries.append((f"board/corner/{j}", "board", p[None]))
    for name, pts in _rail_end_points().items():
        entries.append((f"board/{name}", "board", pts))
    for kind, comp in (("nic_card", cad.nic_card()), ("sc_port", cad.sc_port())):
        for group, pts in comp.keypoints.items():
            for j, p in enumerate(pts):
                entries.append((f"{kind}/{group}/{j}", kind, np.asarray(p, float)[None]))
    return tuple(KeypointType(i, n, k, m) for i, (n, k, m) in enumerate(entries))


@cache
def type_index() -> dict[str, KeypointType]:
    return {t.name: t for t in catalog()}


def types_of(kind: str) -> tuple[KeypointType, ...]:
    return tuple(t for t in catalog() if t.kind == kind)


@cache
def port_frames() -> dict[str, dict[str, Mat4]]:
    """``{kind: {port_name: comp_T_port}}``."""
    nic, sc = cad.nic_card(), cad.sc_port()
    return {
        "nic_card": {p: nic.frames[p] for p in PORT_NAMES["nic_card"]},
        "sc_port": {p: sc.frames[p] for p in PORT_NAMES["sc_port"]},
    }


def board_T_component(kind: str, rail: int, t: float, yaw: float) -> Mat4:
    if kind == "nic_card":
        return cad.board_T_nic_mount(rail, t, yaw)
    if kind == "sc_port":
        return cad.board_T_sc_port(rail, t, yaw)
    raise ValueError(f"component kind {kind!r} has no rail; use one of {tuple(KIND_RAILS)}")


def nominal_yaw_in_board(kind: str) -> float:
    """Yaw of the component frame's x axis in the board frame at rail yaw 0."""
    T = board_T_component(kind, 0, 0.0, 0.0)
    return float(np.arctan2(T[1, 0], T[0, 0]))


__all__ = [
    "COMPONENT_KINDS",
    "KIND_RAILS",
    "KeypointType",
    "board_T_component",
    "catalog",
    "module_name",
    "parse_module",
    "port_frames",
    "type_index",
    "types_of",
]
