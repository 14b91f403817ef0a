"""Per keypoint type, what association needs from the CAD: its kind, its height above the board and
its in-plane model point; every board model point with its type."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from insertkit.tracker.keypoints import board_T_component, catalog

KIND_CODE = {"board": 0, "nic_card": 1, "sc_port": 2}
KIND_OF_CODE = {v: k for k, v in KIND_CODE.items()}


@dataclass(frozen=True)
class _TypeTables:
    kind: NDArray[np.int64]  # (T,)
    height: NDArray[np.float64]  # (T,) above the board frame origin (board z)
    model_xy: NDArray[np.float64]  # (T, 2) component types: in-plane model point (R0 applied)
    board_models: dict[int, NDArray[np.float64]]  # board types: (M, 2) model points in the board frame


def _tables() -> _TypeTables:
    cat = catalog()
    kind = np.array([KIND_CODE[t.kind] for t in cat])
    height = np.zeros(len(cat))
    model_xy = np.full((len(cat), 2), np.nan)
    board_models: dict[int, NDArray[np.float64]] = {}
    for t in cat:
        if t.kind == "board":
            height[t.index] = t.model[0, 2]
            board_models[t.index] = t.model[:, :2].copy()
            continue
        T0 = board_T_component(t.kind, 0, 0.0, 0.0)
        m = T0[:3, :3] @ t.model[0]
        height[t.index] = T0[2, 3] + m[2]
        model_xy[t.index] = m[:2]
    return _TypeTables(kind, height, model_xy, board_models)


TABLES = _tables()
#: Every board model point (board frame) and its type: what a board hypothesis predicts.
BOARD_POINTS = np.concatenate([t.model for t in catalog() if t.kind == "board"])
BOARD_TYPES = np.concatenate([[t.index] * len(t.model) for t in catalog() if t.kind == "board"]).astype(
    np.int64
)
