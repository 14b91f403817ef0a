"""Lifting: each detected pixel, in any one view, back-projected to the one world point at its type's
height above the flat board (the package docstring, step 1)."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from insertkit.calib.camera import CameraModel
from insertkit.tracker.association.tables import TABLES
from insertkit.tracker.detection import Detection
from insertkit.tracker.geometry import backproject_to_heights
from insertkit.transforms import Mat4


@dataclass
class Lifted:
    """All detections of one frame, flattened, with their back-projected world points."""

    cam: NDArray[np.int64]
    det: NDArray[np.int64]
    type_id: NDArray[np.int64]
    kind: NDArray[np.int64]
    p: NDArray[np.float64]  # (N, 3) world, NaN where the ray misses the plane
    uv: NDArray[np.float64]
    sigma: NDArray[np.float64]
    camera_names: tuple[str, ...]
    tol: NDArray[np.float64] | None = None  # (N,) m: how far from its model point a detection may land

    @property
    def valid(self) -> NDArray[np.bool_]:
        return np.isfinite(self.p[:, 0])


def lift(
    detections: Mapping[str, Detection],
    cameras: Mapping[str, CameraModel],
    world_T_cams: Mapping[str, Mat4],
    board_z: float,
    plane_gate: float = 0.004,
) -> Lifted:
    names = tuple(c for c in detections if c in cameras)
    cams, dets, tids, ps, uvs, sig, tols = [], [], [], [], [], [], []
    for ci, name in enumerate(names):
        d = detections[name]
        if len(d) == 0:
            continue
        tid = d.type_ids
        p, _ = backproject_to_heights(cameras[name], world_T_cams[name], d.uv, board_z + TABLES.height[tid])
        rng = np.linalg.norm(p - world_T_cams[name][:3, 3], axis=1)
        # 2.5 sigma of the detector's pixel noise at that range, on the plane (grazing rays stretch it)
        tols.append(np.nan_to_num(2.5 * d.sigma_px * rng / cameras[name].fx, nan=0.0) * 1.5)
        cams.append(np.full(len(d), ci))
        dets.append(np.arange(len(d)))
        tids.append(tid)
        ps.append(p)
        uvs.append(d.uv)
        sig.append(d.sigma_px)
    if not cams:
        z = np.zeros(0, np.int64)
        return Lifted(z, z, z, z, np.zeros((0, 3)), np.zeros((0, 2)), np.zeros(0), names, np.zeros(0))
    tid = np.concatenate(tids)
    return Lifted(
        np.concatenate(cams),
        np.concatenate(dets),
        tid,
        TABLES.kind[tid],
        np.concatenate(ps),
        np.concatenate(uvs),
        np.concatenate(sig),
        names,
        np.maximum(np.concatenate(tols), plane_gate),
    )
