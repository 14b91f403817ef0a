"""Re-association by projection: every later frame's detections (and each round of the first frame's
fit) matched to the nearest predicted model point of their type under the current estimate, and the
reprojection errors that gate them."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from functools import cache
from typing import Any

import gtsam
import numpy as np
from numpy.typing import NDArray

from insertkit.calib.camera import CameraModel
from insertkit.tracker import graph as G  # noqa: N812
from insertkit.tracker.association import Lifted
from insertkit.tracker.config import TrackerConfig
from insertkit.tracker.detection import Detection
from insertkit.tracker.geometry import project_world
from insertkit.tracker.keypoints import catalog
from insertkit.transforms import Mat4, inv


@dataclass
class Slot:
    """A rail the state holds a component on."""

    kind: str
    rail: int


@dataclass
class Association:
    """One detection on one model point of one part (``pose_key``: the board or a component)."""

    camera: str
    det: int
    pose_key: int
    pt_key: int
    uv: NDArray[np.float64]
    sigma: float
    type_id: int
    model_index: int


def prediction_table(
    values: gtsam.Values, slots: Mapping[int, Slot]
) -> tuple[NDArray[np.int64], NDArray[np.int64], NDArray[np.uint64], NDArray[np.uint64], NDArray[np.float64]]:
    """Every model point of the board and the present components: (type_id, model_index, pose_key,
    pt_key, world point), in catalogue order (board points first per type, then per slot)."""
    tables = _model_tables()
    parts: list[tuple[Any, ...]] = []
    wTb = G.world_T_board(values)
    bt = tables["board"]
    parts.append((bt[0], bt[1], np.full(len(bt[0]), G.B_KEY, np.uint64), bt[2], bt[3], wTb, bt[4]))
    for s, slot in slots.items():
        ct = tables[slot.kind]
        T = G.world_T_component(values, s)
        parts.append((ct[0], ct[1], np.full(len(ct[0]), G.comp_key(s), np.uint64), ct[2], ct[3], T, ct[4]))
    # catalogue order (type by type; a component type's points slot by slot): the order the
    # associations, hence the factors, come in
    order = np.concatenate([p[6] for p in parts])
    world = np.concatenate([p[4] @ p[5][:3, :3].T + p[5][:3, 3] for p in parts])
    cat = [np.concatenate([p[i] for p in parts]) for i in range(4)]
    o = np.argsort(order, kind="stable")
    return cat[0][o], cat[1][o], cat[2][o], cat[3][o], world[o]


def associate(
    values: gtsam.Values,
    slots: Mapping[int, Slot],
    dets: Mapping[str, Detection],
    wTc: Mapping[str, Mat4],
    cameras: Mapping[str, CameraModel],
    config: TrackerConfig,
) -> tuple[list[Association], NDArray[np.float64]]:
    """Nearest prediction of the same type within the pixel gate; one detection per predicted point
    (the nearest; ties to the earlier detection). Also each association's distance to its prediction:
    its reprojection error (px) under ``values``."""
    c = config
    out: list[Association] = []
    dists: list[NDArray[np.float64]] = []
    table = None
    for name, d in dets.items():
        if not len(d):
            continue
        if table is None:
            table = prediction_table(values, slots)
            tid, mj, pk, ptk, world = table
            preds = list(zip(pk.tolist(), ptk.tolist(), tid.tolist(), mj.tolist(), strict=True))
            by_type = np.argsort(tid, kind="stable")  # predictions grouped by type, in table order
            sorted_tid = tid[by_type]
        # each detection against the predictions of its type only (at most one per rail or board point)
        dtid = d.type_ids
        lo, hi = np.searchsorted(sorted_tid, dtid, "left"), np.searchsorted(sorted_tid, dtid, "right")
        width = int((hi - lo).max())
        if not width:
            continue
        pos = lo[:, None] + np.arange(width)[None]  # (detections, candidates) in the sorted table
        cand = by_type[np.minimum(pos, len(tid) - 1)]
        puv = project_world(cameras[name], inv(wTc[name]), world)
        du = puv[cand] - d.uv[:, None, :]
        dist = np.sqrt(du[..., 0] * du[..., 0] + du[..., 1] * du[..., 1])
        dist[~np.isfinite(dist) | (pos >= hi[:, None])] = np.inf
        best = np.argmin(dist, axis=1)  # the first of equals: the earliest prediction in the table
        rmin = cand[np.arange(len(d)), best]
        dmin = dist[np.arange(len(d)), best]
        gate = np.maximum(c.pixel_gate_min, c.pixel_gate_sigma * d.sigma_px)
        ks = np.flatnonzero(dmin < gate)
        if not len(ks):
            continue
        rs, ds = rmin[ks], dmin[ks]
        order = np.lexsort((ks, ds, rs))  # per prediction: nearest, then earliest detection
        win = order[np.r_[True, rs[order][1:] != rs[order][:-1]]]
        _, first = np.unique(rs, return_index=True)  # a prediction's first claim fixes its order
        win = win[np.argsort(first, kind="stable")]
        sigma = d.sigma_px.tolist()
        for k, r in zip(ks[win].tolist(), rs[win].tolist(), strict=True):
            pose_key, pt_key, type_id, model_index = preds[r]
            out.append(Association(name, k, pose_key, pt_key, d.uv[k], sigma[k], type_id, model_index))
        dists.append(ds[win])
    return out, np.concatenate(dists) if dists else np.zeros(0)


def residuals(
    assocs: Sequence[Association],
    values: gtsam.Values,
    wTc: Mapping[str, Mat4],
    cameras: Mapping[str, CameraModel],
) -> NDArray[np.float64]:
    """Reprojection error (px) of each association under ``values``."""
    out = np.full(len(assocs), np.inf)
    if not assocs:
        return out
    cat = catalog()
    model = np.array([cat[a.type_id].model[a.model_index] for a in assocs])
    pose_keys = np.array([a.pose_key for a in assocs], np.uint64)
    world = np.empty((len(assocs), 3))
    for key in np.unique(pose_keys):
        m = pose_keys == key
        T = values.atPose3(int(key)).inverse().matrix()  # world_T_object
        world[m] = model[m] @ T[:3, :3].T + T[:3, 3]
    cams = np.array([a.camera for a in assocs])
    uv = np.array([a.uv for a in assocs])
    for name in set(cams.tolist()):
        m = cams == name
        pred = project_world(cameras[name], inv(wTc[name]), world[m])
        out[m] = np.linalg.norm(pred - uv[m], axis=1)
    out[~np.isfinite(out)] = np.inf
    return out


def from_lifted(lifted: Lifted, k: int, pose_key: int, model_index: int) -> Association:
    """The association of lifted detection ``k`` with model point ``model_index`` of the part ``pose_key``."""
    tid = int(lifted.type_id[k])
    return Association(
        lifted.camera_names[lifted.cam[k]],
        int(lifted.det[k]),
        pose_key,
        G.point_key(tid, model_index),
        lifted.uv[k],
        float(lifted.sigma[k]),
        tid,
        model_index,
    )


@cache
def _model_tables() -> dict[str, tuple]:
    """Per kind, the catalogue's model points as arrays: (type_id, model_index, pt_key, model point,
    catalogue position); the board's types carry all their model points, a component's one each."""
    out: dict[str, list] = {}
    for pos, t in enumerate(catalog()):
        rows = out.setdefault(t.kind, [])
        models = t.model if t.kind == "board" else t.model[:1]
        for j, m in enumerate(models):
            rows.append((t.index, j, G.point_key(t.index, j), np.asarray(m, float), pos))
    tables = {
        k: (
            np.array([r[0] for r in rows], np.int64),
            np.array([r[1] for r in rows], np.int64),
            np.array([r[2] for r in rows], np.uint64),
            np.array([r[3] for r in rows], float).reshape(-1, 3),
            np.array([r[4] for r in rows], np.int64),
        )
        for k, rows in out.items()
    }
    for arrays in tables.values():  # shared by every tracker: read-only
        for a in arrays:
            a.setflags(write=False)
    return tables


def assoc_key(a: Association) -> tuple[str, int, int, int]:
    """What identifies an association: which detection, on which model point of which part."""
    return (a.camera, a.det, a.pose_key, a.pt_key)
