"""Which detection belongs to which part: component instances and the board pose hypothesis.

Detections carry a keypoint type but no instance, and the eval gives only the task, not the layout, so the
tracker has to find the cards and the rail each one stands on. The method:

1. **Lift.** The board lies flat at a known height (tight z/roll/pitch priors), and every keypoint's height
   above the board top is fixed by the CAD whatever the board's x, y, yaw and the rail offsets are. So each
   detected pixel, in any single view, back-projects to one world point: its ray meets the plane at its
   type's height.
2. **Component instances.** Per component kind, a multi-instance RANSAC in the board plane: two lifted
   detections of different types propose an in-plane rigid pose of one card (or SC port), the pose with the
   most detections within ``plane_gate`` wins, is refined (2-D Procrustes) and its detections are removed;
   repeat until nothing has ``min_instance_support`` detections of ``min_instance_types`` types.
3. **Board pose.** A generalized Hough transform over (yaw, x, y) of the board: for each yaw on a grid
   over the prior range, every board-feature detection votes for the board origins that put it on a model
   point of its type (corners are unique, rail-stripe ends repeat on all 7 rails), and every component
   instance votes along the segment of origins that put it on one of its kind's rails within the translation
   and yaw limits. The best-voted hypotheses are refined and re-scored by explained detections; the winner
   fixes the rail of every instance (the rail index is never a continuous variable).
4. **Cross-view check.** Detections of the same (instance, keypoint) in two or more views are triangulated
   (``gtsam.triangulatePoint3``); one whose reprojection disagrees by more than the pixel gate is dropped.

The result initializes the GTSAM fit (``graph.py``), which then re-associates by projection.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from functools import cache

import cv2
import numpy as np
from numpy.typing import NDArray

from insertkit.calib.camera import CameraModel
from insertkit.tracker.config import TrackerConfig
from insertkit.tracker.detection import Detection
from insertkit.tracker.geometry import (
    backproject_to_heights,
    pinhole,
    project_world,
    rigid_2d,
    rot2,
    triangulate,
    wrap_angle,
)
from insertkit.tracker.keypoints import KIND_RAILS, board_T_component, catalog
from insertkit.transforms import Mat4, inv, make_T, rot_z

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


@dataclass
class Instance:
    """One component found in the board plane: in-plane pose and the lifted detections that support it."""

    kind: str
    phi: float  # world yaw of the component (model_xy axes)
    c: NDArray[np.float64]  # world xy of the component origin
    members: NDArray[np.int64]  # indices into Lifted
    rail: int | None = None
    t: float = 0.0
    psi: float = 0.0

    @property
    def support(self) -> int:
        return len(self.members)


def find_instances(lifted: Lifted, kind: str, config: TrackerConfig, seed: int = 0) -> list[Instance]:
    """Multi-instance RANSAC of one component kind's rigid in-plane pose (see the module docstring)."""
    code = KIND_CODE[kind]
    rng = np.random.default_rng(seed)
    pool = np.flatnonzero((lifted.kind == code) & lifted.valid)
    out: list[Instance] = []
    tol_all = lifted.tol if lifted.tol is not None else np.full(len(lifted.cam), config.plane_gate)
    while len(pool) >= config.min_instance_support:
        gate = tol_all[pool]
        P = lifted.p[pool, :2]
        M = TABLES.model_xy[lifted.type_id[pool]]
        tp = lifted.type_id[pool]
        dP = np.linalg.norm(P[:, None] - P[None], axis=2)
        dM = np.linalg.norm(M[:, None] - M[None], axis=2)
        ok = (
            (tp[:, None] != tp[None])
            & (dM > 0.004)
            & (np.abs(dP - dM) < gate[:, None] + gate[None])
            & (dP < 0.1)
        )
        ii, jj = np.nonzero(np.triu(ok, 1))
        if len(ii) == 0:
            break
        if len(ii) > config.ransac_pairs:
            pick = rng.choice(len(ii), config.ransac_pairs, replace=False)
            ii, jj = ii[pick], jj[pick]
        vp, vm = P[jj] - P[ii], M[jj] - M[ii]
        phi = np.arctan2(vp[:, 1], vp[:, 0]) - np.arctan2(vm[:, 1], vm[:, 0])
        cs, sn = np.cos(phi), np.sin(phi)
        # c = P_i - R(phi) M_i
        cx = P[ii, 0] - (cs * M[ii, 0] - sn * M[ii, 1])
        cy = P[ii, 1] - (sn * M[ii, 0] + cs * M[ii, 1])
        px = cx[:, None] + cs[:, None] * M[None, :, 0] - sn[:, None] * M[None, :, 1]
        py = cy[:, None] + sn[:, None] * M[None, :, 0] + cs[:, None] * M[None, :, 1]
        res = np.hypot(px - P[None, :, 0], py - P[None, :, 1])
        best = int(np.argmax((res < gate[None]).sum(1)))
        inl = res[best] < gate
        ang, c = float(phi[best]), np.array([cx[best], cy[best]])
        for _ in range(3):
            if inl.sum() < 2:
                break
            ang, c = rigid_2d(M[inl], P[inl])
            r = np.linalg.norm(M @ rot2(ang).T + c - P, axis=1)
            inl = r < gate
        if inl.sum() < config.min_instance_support or len(set(tp[inl])) < config.min_instance_types:
            break
        out.append(Instance(kind, float(wrap_angle(ang)), c, pool[inl]))
        pool = pool[~inl]
    return out


@dataclass
class BoardHypothesis:
    yaw: float
    origin: NDArray[np.float64]  # world xy of the board frame origin
    score: float = 0.0
    board_members: dict[int, int] = field(default_factory=dict)  # lifted index -> model point index
    instances: list[Instance] = field(default_factory=list)
    dropped: list[Instance] = field(default_factory=list)
    rivals: list[BoardHypothesis] = field(default_factory=list)
    missing: int = 0  # board features predicted in plain view that nothing detected

    def world_T_board(self, z: float) -> Mat4:
        return make_T(rot_z(self.yaw), (self.origin[0], self.origin[1], z))


@cache
def _rail_origin_t(kind: str, rail: int) -> tuple[float, float]:
    T = board_T_component(kind, rail, 0.0, 0.0)
    return float(T[0, 3]), float(T[1, 3])


def _rail_origin(kind: str, rail: int) -> NDArray[np.float64]:
    return np.array(_rail_origin_t(kind, rail))


@cache
def _rail_ys(kind: str) -> NDArray[np.float64]:
    """Board-frame y of each rail line of ``kind`` (read-only)."""
    ys = np.array([_rail_origin_t(kind, i)[1] for i in range(len(KIND_RAILS[kind]))])
    ys.setflags(write=False)
    return ys


def _yaw_limit(kind: str, config: TrackerConfig) -> float:
    return config.nic_yaw_limit if kind == "nic_card" else 3.0 * config.sc_yaw_sigma


def place_on_rail(inst: Instance, yaw: float, origin: NDArray[np.float64], config: TrackerConfig):
    """(rail, t, psi, ok) of an instance under a board pose: its nearest rail of the kind."""
    R = rot2(yaw)
    q = R.T @ (inst.c - origin)
    psi = float(wrap_angle(inst.phi - yaw))
    rails = KIND_RAILS[inst.kind]
    ys = _rail_ys(inst.kind)
    i = int(np.argmin(np.abs(q[1] - ys)))
    t = float(q[0] - _rail_origin(inst.kind, i)[0])
    lim = config.limits.for_rail(rails[i])
    ok = (
        abs(q[1] - ys[i]) < config.rail_gate
        and lim.min_translation - config.limit_margin <= t <= lim.max_translation + config.limit_margin
        and abs(psi) <= _yaw_limit(inst.kind, config) + config.yaw_margin
    )
    return i, t, psi, ok


def _board_pairs(lifted: Lifted) -> tuple[NDArray[np.int64], NDArray[np.float64], NDArray[np.int64]]:
    """Every (board detection, candidate model point) pair: lifted index, model xy, model index."""
    idx = np.flatnonzero((lifted.kind == 0) & lifted.valid)
    ks, ms, js = [], [], []
    for k in idx:
        m = TABLES.board_models[int(lifted.type_id[k])]
        ks.append(np.full(len(m), k))
        ms.append(m)
        js.append(np.arange(len(m)))
    if not ks:
        return np.zeros(0, np.int64), np.zeros((0, 2)), np.zeros(0, np.int64)
    return np.concatenate(ks), np.concatenate(ms), np.concatenate(js)


def _rail_segments(kind: str, config: TrackerConfig, step: float) -> NDArray[np.float64]:
    """Board-frame origins of a component of ``kind`` on each of its rails over the translation limits."""
    out = []
    for i, rail in enumerate(KIND_RAILS[kind]):
        lim = config.limits.for_rail(rail)
        ts = np.arange(
            lim.min_translation - config.limit_margin, lim.max_translation + config.limit_margin, step
        )
        out.append(_rail_origin(kind, i)[None] + np.column_stack([ts, np.zeros_like(ts)]))
    return np.concatenate(out)


INSTANCE_VOTE = 3.0  # Hough weight of one component instance, in board-feature detections


def _hough(lifted: Lifted, instances: Sequence[Instance], config: TrackerConfig, top: int = 8, pairs=None):
    """Peaks of the (yaw, x, y) vote array for the board origin (see the module docstring)."""
    b = config.hough_bin
    m = config.hough_margin
    x0, x1 = config.board_x_range[0] - m, config.board_x_range[1] + m
    y0, y1 = config.board_y_range[0] - m, config.board_y_range[1] + m
    nx, ny = int(np.ceil((x1 - x0) / b)), int(np.ceil((y1 - y0) / b))
    yaws = np.arange(
        config.board_yaw_range[0] - config.yaw_margin,
        config.board_yaw_range[1] + config.yaw_margin + 1e-9,
        config.hough_yaw_step,
    )
    ny_, cs, sn = len(yaws), np.cos(yaws), np.sin(yaws)
    size = ny_ * nx * ny

    def cells(P: NDArray[np.float64], M: NDArray[np.float64]) -> tuple[NDArray[np.int64], NDArray[np.bool_]]:
        # votes o = P - R(yaw) M for every yaw: (Y, K, 2)
        vx = P[None, :, 0] - (cs[:, None] * M[None, :, 0] - sn[:, None] * M[None, :, 1])
        vy = P[None, :, 1] - (sn[:, None] * M[None, :, 0] + cs[:, None] * M[None, :, 1])
        ix = np.floor((vx - x0) / b).astype(np.int64)
        iy = np.floor((vy - y0) / b).astype(np.int64)
        ok = (ix >= 0) & (ix < nx) & (iy >= 0) & (iy < ny)
        flat = (np.arange(ny_)[:, None] * nx + ix) * ny + iy
        return flat, ok

    H = np.zeros(size, np.float32)  # small integer counts (+ multiples of 3): exact in float32
    ks, ms, _ = pairs if pairs is not None else _board_pairs(lifted)
    if len(ks):
        flat, ok = cells(lifted.p[ks, :2], ms)
        H += np.bincount(flat[ok], minlength=size)
    H = H.reshape(ny_, nx, ny)
    S = H[:, :-1, :-1] + H[:, 1:, :-1] + H[:, :-1, 1:] + H[:, 1:, 1:]
    segs = {kind: _rail_segments(kind, config, b / 2) for kind in KIND_RAILS}
    for inst in instances:
        seg = segs[inst.kind]
        flat, ok = cells(np.repeat(inst.c[None], len(seg), 0), seg)
        psi = wrap_angle(inst.phi - yaws)
        ok &= (np.abs(psi) <= _yaw_limit(inst.kind, config) + config.yaw_margin)[:, None]
        yi, rem = np.divmod(flat[ok], nx * ny)
        ix, iy = np.divmod(rem, ny)
        # a vote in bin (a, b) lies in the boxes (a-1..a, b-1..b); count each instance once per box
        boxes = []
        for da in (0, -1):
            for db in (0, -1):
                a, c = ix + da, iy + db
                good = (a >= 0) & (a < nx - 1) & (c >= 0) & (c < ny - 1)
                boxes.append((yi[good] * (nx - 1) + a[good]) * (ny - 1) + c[good])
        mark = np.zeros(S.size, bool)
        for bx in boxes:
            mark[bx] = True
        flatS = S.reshape(-1)
        np.add(flatS, INSTANCE_VOTE, out=flatS, where=mark)
    # best yaw per origin cell, then the strongest distinct cells
    yaw_best = S.argmax(0)
    # float64 for the selection: the same tie order as the float64 vote array this once was
    S2 = np.take_along_axis(S, yaw_best[None], 0)[0].reshape(-1).astype(np.float64)
    n_top = min(20 * top, S2.size)
    best = np.argpartition(S2, -n_top)[-n_top:]
    order = best[np.argsort(S2[best])[::-1]]
    ii, jj = np.unravel_index(order, (nx - 1, ny - 1))
    scores = S2[order].tolist()
    cand_yaw = yaws[yaw_best[ii, jj]].tolist()
    cand_o = np.column_stack([x0 + (ii + 1) * b, y0 + (jj + 1) * b])
    kept: list[tuple[float, float, NDArray[np.float64]]] = []
    for n, s in enumerate(scores):
        if s <= 0:
            break
        o = cand_o[n]
        if all(np.linalg.norm(o - k[2]) > 0.006 for k in kept):
            kept.append((s, cand_yaw[n], o.copy()))
        if len(kept) >= top:
            break
    return kept


def _score_hypothesis(
    lifted: Lifted,
    instances: Sequence[Instance],
    yaw: float,
    origin: NDArray[np.float64],
    config: TrackerConfig,
    pairs=None,
) -> BoardHypothesis:
    """Refine (yaw, origin) on the detections it explains and count them (``pairs``: ``_board_pairs``
    of ``lifted``, computed once per frame by the caller)."""
    hyp = BoardHypothesis(yaw, origin.copy())
    ks, ms, js = pairs if pairs is not None else _board_pairs(lifted)
    P = lifted.p[ks, :2] if len(ks) else np.zeros((0, 2))
    tol = lifted.tol
    members: dict[int, int] = {}
    placed: list[Instance] = []
    dropped: list[Instance] = []
    for _ in range(4):
        R = rot2(hyp.yaw)
        members = {}
        src_parts, dst_parts = [], []
        if len(ks):
            d = np.linalg.norm(ms @ R.T + hyp.origin - P, axis=1)
            order = np.lexsort((d, ks))  # per detection, nearest candidate first
            first = np.ones(len(order), bool)
            first[1:] = ks[order][1:] != ks[order][:-1]
            sel = order[first]
            gate = 1.5 * (tol[ks[sel]] if tol is not None else config.plane_gate)
            sel = sel[d[sel] < gate]
            members = dict(zip(ks[sel].tolist(), js[sel].tolist(), strict=True))
            src_parts.append(ms[sel])
            dst_parts.append(P[sel])
        placed, dropped = [], []
        for inst in instances:
            rail, t, psi, ok = place_on_rail(inst, hyp.yaw, hyp.origin, config)
            if ok:
                placed.append(Instance(inst.kind, inst.phi, inst.c, inst.members, rail, t, psi))
                # the component origin sits on the rail line (its t read off the current estimate)
                reps = max(1, inst.support // 4)
                src_parts.append(np.tile(_rail_origin(inst.kind, rail) + np.array([t, 0.0]), (reps, 1)))
                dst_parts.append(np.tile(inst.c, (reps, 1)))
            else:
                dropped.append(inst)
        src = np.concatenate(src_parts) if src_parts else np.zeros((0, 2))
        dst = np.concatenate(dst_parts) if dst_parts else np.zeros((0, 2))
        if len(src) >= 2 and (len(members) >= 2 or len({(i.kind, i.rail) for i in placed}) >= 2):
            ang, o = rigid_2d(src, dst)
            hyp.yaw, hyp.origin = float(ang), o
        elif len(src) >= 1:  # one correspondence: shift only
            hyp.origin = hyp.origin + np.mean(dst - (src @ R.T + hyp.origin), axis=0)
    # two instances on one rail: keep the better supported
    by_rail: dict[tuple[str, int | None], Instance] = {}
    for inst in sorted(placed, key=lambda i: -i.support):
        key = (inst.kind, inst.rail)
        if key in by_rail:
            dropped.append(inst)
        else:
            by_rail[key] = inst
    hyp.board_members = members
    hyp.instances = list(by_rail.values())
    hyp.dropped = dropped
    penalty = sum(i.support for i in dropped)
    hyp.score = len(members) + sum(i.support for i in hyp.instances) - 0.5 * penalty
    return hyp


def board_hypothesis(
    lifted: Lifted,
    instances: Sequence[Instance],
    config: TrackerConfig,
    views: Sequence[tuple[CameraModel, Mat4]] | None = None,
) -> BoardHypothesis | None:
    """The best-scoring board hypothesis; ``.rivals`` holds the others worth comparing: the Hough
    peaks and the best one moved by one rail pitch either way (the board's rails repeat every 40-41 mm,
    so a view that sees neither a board corner nor the end of the rail pattern cannot tell them apart).

    With ``views`` (camera, world_T_cam per ``lifted.camera_names``) a hypothesis also pays for board
    features it predicts in plain view that no detection shows (``_missing_all``): what separates a board
    shifted by one rail from the true one when both explain every detection."""
    pairs = _board_pairs(lifted)
    cands = _hough(lifted, instances, config, pairs=pairs)
    scored = [_score_hypothesis(lifted, instances, yaw, o, config, pairs) for _, yaw, o in cands]
    if not scored:
        return None
    best = max(scored, key=lambda h: h.score)
    R = rot2(best.yaw)
    for pitch in (0.040, -0.040, 0.041, -0.041):
        o = best.origin + R @ np.array([0.0, pitch])
        scored.append(_score_hypothesis(lifted, instances, best.yaw, o, config, pairs))
    if views is not None:
        hulls = _occluders(instances, views, config)
        for h, miss in zip(scored, _missing_all(scored, lifted, views, hulls, config), strict=True):
            h.missing = miss
            h.score -= config.missing_weight * h.missing
    best = max(scored, key=lambda h: h.score)
    best.rivals = [h for h in scored if h is not best]
    return best


def _instance_points(inst: Instance, config: TrackerConfig) -> NDArray[np.float64]:
    """World points of all of an instance's keypoints (in-plane pose + the CAD heights)."""
    idx = np.array([t.index for t in catalog() if t.kind == inst.kind])
    m = TABLES.model_xy[idx] @ rot2(inst.phi).T + inst.c
    return np.column_stack([m, config.board_z + TABLES.height[idx]])


def _occluders(
    instances: Sequence[Instance], views, config: TrackerConfig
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


def _missing_all(
    hyps: Sequence[BoardHypothesis], lifted: Lifted, views, hulls, config: TrackerConfig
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
        sel = lifted.cam == ci
        du = uv[ok][:, None, :] - lifted.uv[sel][None, :, :]
        same = types[ok][:, None] == lifted.type_id[sel][None, :]
        near = same & (np.linalg.norm(du, axis=2) <= m)
        miss[np.flatnonzero(ok)[~near.any(axis=1)]] += 1
    return [int(v) for v in miss.reshape(nh, nb).sum(1)]


def assignment(h: BoardHypothesis) -> dict[tuple[str, int | None], frozenset[int]]:
    """Which detections each (kind, rail) got: two hypotheses disagree where these differ."""
    return {(i.kind, i.rail): frozenset(int(m) for m in i.members) for i in h.instances}


def ambiguous_rivals(best: BoardHypothesis, config: TrackerConfig, module: tuple[str, int] | None = None):
    """Rivals that explain the detections about as well as ``best`` (within ``ambiguity_margin``
    detections) but put a different component on ``module``'s rail (or, without a module, on any rail)."""
    out = []
    mine = assignment(best)
    for h in best.rivals:
        if h.score < best.score - config.ambiguity_margin:
            continue
        theirs = assignment(h)
        if module is not None:
            if mine.get(module) != theirs.get(module):
                out.append(h)
        elif mine != theirs:
            out.append(h)
    return out


def cross_view_outliers(
    lifted: Lifted,
    groups: Mapping[tuple, Sequence[int]],
    cameras: Sequence[CameraModel],
    world_T_cams: Sequence[Mat4],
    cam_T_worlds: Sequence[Mat4],
    gate_px: float,
) -> set[int]:
    """Lifted indices whose view disagrees with the triangulation of the same keypoint's other views."""

    bad: set[int] = set()
    pinholes = [pinhole(c, T) for c, T in zip(cameras, world_T_cams, strict=True)]
    rows_k, rows_X = [], []  # every member of a triangulated group, with its group's point
    for members in groups.values():
        if len(members) < 3:  # two views cannot say which one is wrong
            continue
        cams = [int(lifted.cam[k]) for k in members]
        try:
            X = triangulate(
                [cameras[c] for c in cams],
                [world_T_cams[c] for c in cams],
                [lifted.uv[k] for k in members],
                [pinholes[c] for c in cams],
            )
        except RuntimeError:
            continue
        rows_k.extend(int(k) for k in members)
        rows_X.extend([X] * len(members))
    if not rows_k:
        return bad
    ks, Xs = np.array(rows_k), np.array(rows_X)
    for c in np.unique(lifted.cam[ks]):  # one projection per view
        m = lifted.cam[ks] == c
        uv = project_world(cameras[c], cam_T_worlds[c], Xs[m])
        err = np.linalg.norm(uv - lifted.uv[ks[m]], axis=1)
        out = ~np.all(np.isfinite(uv), axis=1) | (err > gate_px * lifted.sigma[ks[m]])
        bad.update(ks[m][out].tolist())
    return bad


__all__ = [
    "BoardHypothesis",
    "Instance",
    "Lifted",
    "ambiguous_rivals",
    "assignment",
    "board_hypothesis",
    "cross_view_outliers",
    "find_instances",
    "lift",
    "place_on_rail",
]
