"""The cross-view check: a keypoint seen in three or more views is triangulated, and a view whose
reprojection disagrees is dropped (the package docstring, step 4)."""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np

from insertkit.calib.camera import CameraModel
from insertkit.tracker.association.lifting import Lifted
from insertkit.tracker.geometry import project_world, triangulate_many
from insertkit.transforms import Mat4


def cross_view_outliers(
    lifted: Lifted,
    groups: Mapping[tuple, Sequence[int]],
    cameras: Sequence[CameraModel],
    world_T_cams: Sequence[Mat4],
    cam_T_worlds: Sequence[Mat4],
    gate_px: float,
) -> set[int]:
    """Lifted indices whose view disagrees with the triangulation of the same keypoint's other views."""
    members = [np.asarray(m, np.int64) for m in groups.values() if len(m) >= 3]  # two cannot say which
    if not members:
        return set()
    ks = np.concatenate(members)
    point = np.repeat(np.arange(len(members)), [len(m) for m in members])
    X, ok = triangulate_many(cameras, world_T_cams, lifted.cam[ks], lifted.uv[ks], point, len(members))
    ks, Xs = ks[ok[point]], X[point[ok[point]]]
    bad: set[int] = set()
    for c in np.unique(lifted.cam[ks]):  # one projection per view
        m = lifted.cam[ks] == c
        uv = project_world(cameras[c], cam_T_worlds[c], Xs[m])
        err = np.linalg.norm(uv - lifted.uv[ks[m]], axis=1)
        out = ~np.all(np.isfinite(uv), axis=1) | (err > gate_px * lifted.sigma[ks[m]])
        bad.update(ks[m][out].tolist())
    return bad
