"""The CAD keypoints of a board configuration, in the world: the truth the oracle projects and the
diagnostics compare against. Pure geometry over ``board/`` (no simulator)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from insertkit.board.config import NIC_RAILS, SC_RAILS, BoardConfig
from insertkit.tracker.keypoints import board_T_component, catalog, module_name, port_frames
from insertkit.transforms import Mat4, transform_points


@dataclass(frozen=True)
class SceneKeypoints:
    """Every catalogue keypoint of a configured board: type name, instance (``board`` or module), world xyz."""

    names: tuple[str, ...]
    instances: tuple[str, ...]
    world_p: NDArray[np.float64]  # (N, 3)


def placed_components(board: BoardConfig) -> dict[str, tuple[str, int, Mat4]]:
    """``{module: (kind, rail, board_T_component)}`` for every present NIC card and SC port."""
    out: dict[str, tuple[str, int, Mat4]] = {}
    for rail_name, ent in board.rails.items():
        if not ent.present:
            continue
        if rail_name in NIC_RAILS:
            kind, i = "nic_card", NIC_RAILS.index(rail_name)
        elif rail_name in SC_RAILS:
            kind, i = "sc_port", SC_RAILS.index(rail_name)
        else:
            continue
        out[module_name(kind, i)] = (kind, i, board_T_component(kind, i, ent.translation, ent.yaw))
    return out


def scene_keypoints(board: BoardConfig) -> SceneKeypoints:
    world_T_board = board.pose.to_matrix()
    names: list[str] = []
    inst: list[str] = []
    pts: list[NDArray[np.float64]] = []
    comps = placed_components(board)
    for t in catalog():
        if t.kind == "board":
            for p in t.model:
                names.append(t.name)
                inst.append("board")
                pts.append(transform_points(world_T_board, p)[0])
            continue
        for module, (kind, _rail, b_T_c) in comps.items():
            if kind == t.kind:
                names.append(t.name)
                inst.append(module)
                pts.append(transform_points(world_T_board @ b_T_c, t.model)[0])
    return SceneKeypoints(tuple(names), tuple(inst), np.array(pts).reshape(-1, 3))


def true_world_T_port(board: BoardConfig, module: str, port: str) -> Mat4:
    comps = placed_components(board)
    if module not in comps:
        raise KeyError(f"module {module!r} is not on this board; present: {sorted(comps)}")
    kind, _, b_T_c = comps[module]
    return board.pose.to_matrix() @ b_T_c @ port_frames()[kind][port]


__all__ = ["SceneKeypoints", "placed_components", "scene_keypoints", "true_world_T_port"]
