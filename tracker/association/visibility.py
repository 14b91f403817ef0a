"""Visibility: which board features a hypothesis puts in plain view (inside an image, off every found
component's image hull) that no detection shows."""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING

import cv2
import numpy as np
from numpy.typing import NDArray

from insertkit.tracker.association.instances import Instance
from insertkit.tracker.association.lifting import Lifted
from insertkit.tracker.association.tables import BOARD_POINTS, BOARD_TYPES, KIND_CODE, TABLES
from insertkit.tracker.config import TrackerConfig
from insertkit.tracker.geometry import project_world, rot2
from insertkit.tracker.keypoints import catalog
from insertkit.transforms import Mat4, inv

if TYPE_CHECKING:
    from insertkit.calib.camera import CameraModel
    from insertkit.tracker.association.hypotheses import BoardHypothesis


def _instance_points(inst: Instance, config: TrackerConfig) -> NDArray[np.float64]:
    """World points of all of an instance's keypoints (in-plane pose + the CAD heights)."""
    idx = np.array([t.index for t in catalog() if t.kind == inst.kind])
    m = TABLES.model_xy[idx] @ rot2(inst.phi).T + inst.c
    return np.column_stack([m, config.board_z + TABLES.height[idx]])


def occluders(
    instances: Sequence[Instance], views: Sequence[tuple[CameraModel, Mat4]], config: TrackerConfig
) -> list[list[NDArray[np.float64]]]:
    """Per view, the image hull of each found component (dilated): board features behind it are unknown."""
    out = []
    for cam, T in views:
        polys = []
        for inst in instances:
            uv = project_world(cam, inv(T), _instance_points(inst, config))
            uv = uv[np.all(np.isfinite(uv), axis=1)]
            if len(uv) >= 3:
                hull = cv2.convexHull(uv.astype(np.float32)).reshape(-1, 2)
                c = hull.mean(0)
                polys.append((hull - c) * 1.15 + c)
        out.append(polys)
    return out


def _in_convex(poly: NDArray[np.float64], q: NDArray[np.float64]) -> NDArray[np.bool_]:
    """Which points ``q`` (N, 2) lie inside the convex polygon ``poly`` (M, 2, either orientation)."""
    a, b = poly, np.roll(poly, -1, axis=0)
    e = b - a
    cross = e[None, :, 0] * (q[:, None, 1] - a[None, :, 1]) - e[None, :, 1] * (q[:, None, 0] - a[None, :, 0])
    return np.all(cross >= 0, axis=1) | np.all(cross <= 0, axis=1)


MISSING_GATE_PX = 24.0  # image margin and detection radius of a board feature counted as missing


def missing_features(
    hyps: Sequence[BoardHypothesis],
    lifted: Lifted,
    views: Sequence[tuple[CameraModel, Mat4]],
    hulls: Sequence[Sequence[NDArray[np.float64]]],
    config: TrackerConfig,
) -> list[int]:
    """Per hypothesis, the board features it puts in plain view (inside an image by `MISSING_GATE_PX`,
    off every found component's hull) with no detection of their type within `MISSING_GATE_PX`; a
    feature counts once per view that misses it. All hypotheses in one projection per view."""
    nh, nb = len(hyps), len(BOARD_POINTS)
    if not nh:
        return []
    P = np.concatenate(
        [BOARD_POINTS @ (T := h.world_T_board(config.board_z))[:3, :3].T + T[:3, 3] for h in hyps]
    )
    types = np.tile(BOARD_TYPES, nh)
    miss = np.zeros(nh * nb, np.int64)  # per point: the views that miss it
    m = MISSING_GATE_PX
    for ci, (cam, T) in enumerate(views):
        uv = project_world(cam, inv(T), P)
        ok = np.all(np.isfinite(uv), axis=1)
        ok &= (uv[:, 0] > m) & (uv[:, 0] < cam.width - m) & (uv[:, 1] > m) & (uv[:, 1] < cam.height - m)
        for poly in hulls[ci]:
            if ok.any():
                ok[ok] &= ~_in_convex(poly, uv[ok])
        if not ok.any():
            continue
        sel = (lifted.cam == ci) & (lifted.kind == KIND_CODE["board"])  # only these share a board type
        du = uv[ok][:, None, :] - lifted.uv[sel][None, :, :]
        same = types[ok][:, None] == lifted.type_id[sel][None, :]
        near = same & (np.linalg.norm(du, axis=2) <= m)
        miss[np.flatnonzero(ok)[~near.any(axis=1)]] += 1
    return [int(v) for v in miss.reshape(nh, nb).sum(1)]
