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
4. **Cross-view check.** Detections of the same (instance, keypoint) in three or more views are triangulated
   (``geometry.triangulate_many``: all keypoints at once); one whose reprojection disagrees by more than
   the pixel gate is dropped.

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
    project_world,
    rigid_2d,
    rot2,
    triangulate_many,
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


@cache
def _type_pairs(code: int) -> tuple[NDArray[np.float64], NDArray[np.bool_]]:
    """Per pair of catalogue types (indexed by type id) of one component kind: the distance of their
    in-plane model points, and whether they may propose a pose (two types, model points apart). Rows of
    other kinds are never read. Read-only."""
    mask = TABLES.kind == code
    M = np.where(mask[:, None], TABLES.model_xy, 0.0)
    d = M[:, None] - M[None]
    dM = np.sqrt(d[..., 0] * d[..., 0] + d[..., 1] * d[..., 1])
    usable = (np.arange(len(M))[:, None] != np.arange(len(M))[None]) & (dM > 0.004)
    for a in (dM, usable):
        a.setflags(write=False)
    return dM, usable


def find_instances(lifted: Lifted, kind: str, config: TrackerConfig, seed: int = 0) -> list[Instance]:
    """Multi-instance RANSAC of one component kind's rigid in-plane pose (see the module docstring)."""
    code = KIND_CODE[kind]
    rng = np.random.default_rng(seed)
    pool0 = np.flatnonzero((lifted.kind == code) & lifted.valid)
    out: list[Instance] = []
    tol_all = lifted.tol if lifted.tol is not None else np.full(len(lifted.cam), config.plane_gate)
    # Which pairs may propose a pose: every test is pairwise, so it is made once for the whole pool (the
    # pairs i < j, row by row) and each round keeps the pairs of detections still left.
    gate0 = tol_all[pool0]
    P0 = lifted.p[pool0, :2]
    tp0 = lifted.type_id[pool0]
    dM_types, usable = _type_pairs(code)
    pi, pj = np.triu_indices(len(pool0), 1)
    dx, dy = P0[pj, 0] - P0[pi, 0], P0[pj, 1] - P0[pi, 1]
    dP = np.sqrt(dx * dx + dy * dy)
    ok = (
        usable[tp0[pi], tp0[pj]]
        & (np.abs(dP - dM_types[tp0[pi], tp0[pj]]) < gate0[pi] + gate0[pj])
        & (dP < 0.1)
    )
    pi, pj = pi[ok], pj[ok]
    left = np.ones(len(pool0), bool)  # detections of ``pool0`` not yet taken by an instance
    while left.sum() >= config.min_instance_support:
        pool = pool0[left]
        gate, P, tp = gate0[left], P0[left], tp0[left]
        M = TABLES.model_xy[tp]
        both = left[pi] & left[pj]
        rank = np.cumsum(left) - 1  # index in ``pool`` of a detection left
        ii, jj = rank[pi[both]], rank[pj[both]]
        if len(ii) == 0:
            break
        if len(ii) > config.ransac_pairs:
            pick = rng.choice(len(ii), config.ransac_pairs, replace=False)
            ii, jj = ii[pick], jj[pick]
        vp, vm = P[jj] - P[ii], M[jj] - M[ii]
        phi = np.arctan2(vp[:, 1], vp[:, 0]) - np.arctan2(vm[:, 1], vm[:, 0])
        # as complex numbers: c = P_i - R(phi) M_i, and every detection's residual |c + R(phi) M - P|
        rot = np.cos(phi) + 1j * np.sin(phi)
        Mc, Pc = M[:, 0] + 1j * M[:, 1], P[:, 0] + 1j * P[:, 1]
        cz = Pc[ii] - rot * Mc[ii]
        z = rot[:, None] * Mc[None]  # (pairs, detections), built in place: it is the big array here
        z += cz[:, None]
        z -= Pc[None]
        res = np.abs(z)
        best = int(np.argmax((res < gate[None]).sum(1)))
        inl = res[best] < gate
        ang, c = float(phi[best]), np.array([cz[best].real, cz[best].imag])
        for _ in range(3):
            if inl.sum() < 2:
                break
            ang, c = rigid_2d(M[inl], P[inl])
            r = np.linalg.norm(M @ rot2(ang).T + c - P, axis=1)
            inl = r < gate
        if inl.sum() < config.min_instance_support or len(set(tp[inl])) < config.min_instance_types:
            break
        out.append(Instance(kind, float(wrap_angle(ang)), c, pool[inl]))
        left[np.flatnonzero(left)[inl]] = False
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


@dataclass(frozen=True)
class _Rails:
    """One component kind's rails in the board frame, as arrays over the rail index (read-only)."""

    x: NDArray[np.float64]  # the component origin at t = 0
    y: NDArray[np.float64]  # the rail line
    t_min: NDArray[np.float64]  # accepted translations, the margin included
    t_max: NDArray[np.float64]


@cache
def _rails(kind: str, config: TrackerConfig) -> _Rails:
    origins = np.array([_rail_origin_t(kind, i) for i in range(len(KIND_RAILS[kind]))])
    lims = [config.limits.for_rail(r) for r in KIND_RAILS[kind]]
    rails = _Rails(
        origins[:, 0],
        origins[:, 1],
        np.array([lim.min_translation - config.limit_margin for lim in lims]),
        np.array([lim.max_translation + config.limit_margin for lim in lims]),
    )
    for a in (rails.x, rails.y, rails.t_min, rails.t_max):
        a.setflags(write=False)
    return rails


def _yaw_limit(kind: str, config: TrackerConfig) -> float:
    return config.nic_yaw_limit if kind == "nic_card" else 3.0 * config.sc_yaw_sigma


def _placements(
    instances: Sequence[Instance],
    yaws: NDArray[np.float64],
    origins: NDArray[np.float64],
    config: TrackerConfig,
) -> tuple[NDArray[np.int64], NDArray[np.float64], NDArray[np.float64], NDArray[np.bool_]]:
    """(rail, t, psi, ok), each (H, N), of N instances under H board poses (``yaws`` (H,), ``origins``
    (H, 2)): each instance's nearest rail of its kind, its translation and yaw there, and whether it
    stands on that rail within the limits."""
    shape = (len(yaws), len(instances))
    rail, ok = np.zeros(shape, np.int64), np.zeros(shape, bool)
    t, psi = np.zeros(shape), np.zeros(shape)
    if not len(instances):
        return rail, t, psi, ok
    cs, sn = np.cos(yaws)[:, None], np.sin(yaws)[:, None]
    c = np.array([inst.c for inst in instances])
    dx, dy = c[None, :, 0] - origins[:, 0, None], c[None, :, 1] - origins[:, 1, None]
    qx, qy = cs * dx + sn * dy, cs * dy - sn * dx  # R(yaw)^T (c - origin)
    psi[:] = wrap_angle(np.array([inst.phi for inst in instances])[None] - yaws[:, None])
    for kind in KIND_RAILS:
        cols = np.array([inst.kind == kind for inst in instances])
        if not cols.any():
            continue
        r = _rails(kind, config)
        off = np.abs(qy[:, cols, None] - r.y)  # (H, n, rails)
        i = np.argmin(off, axis=2)
        tk = qx[:, cols] - r.x[i]
        rail[:, cols], t[:, cols] = i, tk
        ok[:, cols] = (
            (np.take_along_axis(off, i[..., None], 2)[..., 0] < config.rail_gate)
            & (r.t_min[i] <= tk)
            & (tk <= r.t_max[i])
            & (np.abs(psi[:, cols]) <= _yaw_limit(kind, config) + config.yaw_margin)
        )
    return rail, t, psi, ok


def place_on_rail(inst: Instance, yaw: float, origin: NDArray[np.float64], config: TrackerConfig):
    """(rail, t, psi, ok) of an instance under a board pose: its nearest rail of the kind."""
    rail, t, psi, ok = _placements([inst], np.array([yaw]), np.asarray(origin, float)[None], config)
    return int(rail[0, 0]), float(t[0, 0]), float(psi[0, 0]), bool(ok[0, 0])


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


INSTANCE_VOTE = 3  # Hough weight of one component instance, in board-feature detections


@dataclass(frozen=True)
class _HoughGrid:
    """The (x, y, yaw) bins of the board-origin vote, and what the votes of every frame share."""

    x0: float
    y0: float
    step: float  # m, the bin size
    nx: int
    ny: int
    yaws: NDArray[np.float64]
    cs: NDArray[np.float64]
    sn: NDArray[np.float64]
    # per component kind, R(yaw) @ the rail-segment origins (``_rail_segments``): x and y, (Y, S) each
    rotated_segments: dict[str, tuple[NDArray[np.float64], NDArray[np.float64]]]

    def bins(
        self,
        P: NDArray[np.float64],
        RMx: NDArray[np.float64],
        RMy: NDArray[np.float64],
        yi: NDArray[np.int64],
    ) -> tuple[NDArray[np.int64], NDArray[np.bool_]]:
        """Flat bins of the votes ``o = P - R(yaw) M`` (``RMx``, ``RMy``: R(yaw) M at the yaw indices
        ``yi``, (Y', K)) and which of them fall inside the grid. Yaw is the fastest axis of a flat bin,
        so the best yaw of each origin cell is a reduction over contiguous memory."""
        ix = np.floor((P[None, :, 0] - RMx - self.x0) / self.step).astype(np.int64)
        iy = np.floor((P[None, :, 1] - RMy - self.y0) / self.step).astype(np.int64)
        ok = (ix >= 0) & (ix < self.nx) & (iy >= 0) & (iy < self.ny)
        return (ix * self.ny + iy) * len(self.yaws) + yi[:, None], ok


@cache
def _hough_grid(config: TrackerConfig) -> _HoughGrid:
    b = config.hough_bin
    m = config.hough_margin
    x0, x1 = config.board_x_range[0] - m, config.board_x_range[1] + m
    y0, y1 = config.board_y_range[0] - m, config.board_y_range[1] + m
    yaws = np.arange(
        config.board_yaw_range[0] - config.yaw_margin,
        config.board_yaw_range[1] + config.yaw_margin + 1e-9,
        config.hough_yaw_step,
    )
    cs, sn = np.cos(yaws), np.sin(yaws)
    rotated = {}
    for kind in KIND_RAILS:
        seg = _rail_segments(kind, config, b / 2)
        rotated[kind] = (
            cs[:, None] * seg[None, :, 0] - sn[:, None] * seg[None, :, 1],
            sn[:, None] * seg[None, :, 0] + cs[:, None] * seg[None, :, 1],
        )
    grid = _HoughGrid(
        x0, y0, b, int(np.ceil((x1 - x0) / b)), int(np.ceil((y1 - y0) / b)), yaws, cs, sn, rotated
    )
    for a in (yaws, cs, sn, *(r for pair in rotated.values() for r in pair)):  # shared: read-only
        a.setflags(write=False)
    return grid


def _hough(lifted: Lifted, instances: Sequence[Instance], config: TrackerConfig, top: int = 8, pairs=None):
    """Peaks of the (yaw, x, y) vote array for the board origin (see the module docstring)."""
    g = _hough_grid(config)
    nx, ny, n_yaw = g.nx, g.ny, len(g.yaws)
    size = nx * ny * n_yaw
    ks, ms, _ = pairs if pairs is not None else _board_pairs(lifted)
    # integer votes: a (detection, model point) pair votes once per yaw and an instance once per box, so
    # no box holds more than len(ks) + INSTANCE_VOTE * len(instances)
    votes_max = len(ks) + INSTANCE_VOTE * len(instances)
    dtype = np.int16 if votes_max < np.iinfo(np.int16).max else np.int32
    if len(ks):
        cs, sn = g.cs[:, None], g.sn[:, None]
        RMx = cs * ms[None, :, 0] - sn * ms[None, :, 1]
        RMy = sn * ms[None, :, 0] + cs * ms[None, :, 1]
        flat, ok = g.bins(lifted.p[ks, :2], RMx, RMy, np.arange(n_yaw))
        H = np.bincount(flat[ok], minlength=size).astype(dtype).reshape(nx, ny, n_yaw)
    else:
        H = np.zeros((nx, ny, n_yaw), dtype)
    # box (a, b) of 2 x 2 bins: (a..a+1, b..b+1); the big arrays are summed in place
    S = H[:-1, :-1] + H[1:, :-1]
    S += H[:-1, 1:]
    S += H[1:, 1:]
    # instances voting in each box, each once however many of its votes fall there: a bit per instance
    # (eight at a time) marks the bins it votes in, and a box holds the bits of its four bins
    for start in range(0, len(instances), 8):
        hit = np.zeros(size, np.uint8)
        for bit, inst in enumerate(instances[start : start + 8]):
            psi = wrap_angle(inst.phi - g.yaws)
            yi = np.flatnonzero(np.abs(psi) <= _yaw_limit(inst.kind, config) + config.yaw_margin)
            RSx, RSy = g.rotated_segments[inst.kind]
            flat, ok = g.bins(inst.c[None], RSx[yi], RSy[yi], yi)
            hit[flat[ok]] |= np.uint8(1 << bit)
        hit = hit.reshape(nx, ny, n_yaw)
        box = hit[:-1, :-1] | hit[1:, :-1]
        box |= hit[:-1, 1:]
        box |= hit[1:, 1:]
        count = np.bitwise_count(box, out=box)
        S += np.multiply(count, INSTANCE_VOTE, out=count)  # at most 8 instances x 3: fits uint8
    # the best yaw's votes per origin cell, then the strongest distinct cells
    # (float64 for the selection: the same tie order as the float64 vote array this once was)
    S2 = S.max(-1).reshape(-1).astype(np.float64)
    n_top = min(20 * top, S2.size)
    best = np.argpartition(S2, -n_top)[-n_top:]
    order = best[np.argsort(S2[best])[::-1]]
    ii, jj = np.unravel_index(order, (nx - 1, ny - 1))
    scores = S2[order].tolist()
    cand_yaw = g.yaws[S[ii, jj].argmax(-1)].tolist()  # the first of equally voted yaws
    cand_o = np.column_stack([g.x0 + (ii + 1) * g.step, g.y0 + (jj + 1) * g.step])
    taken = np.zeros(len(scores), bool)  # within 6 mm of a candidate kept before
    kept: list[tuple[float, float, NDArray[np.float64]]] = []
    for n, s in enumerate(scores):
        if s <= 0:
            break
        if not taken[n]:
            kept.append((s, cand_yaw[n], cand_o[n].copy()))
            taken |= np.linalg.norm(cand_o - cand_o[n], axis=1) <= 0.006
        if len(kept) >= top:
            break
    return kept


def _score_hypotheses(
    lifted: Lifted,
    instances: Sequence[Instance],
    yaws: NDArray[np.float64],
    origins: NDArray[np.float64],
    config: TrackerConfig,
    pairs,
) -> list[BoardHypothesis]:
    """Refine each start (``yaws`` (H,), ``origins`` (H, 2)) on the detections it explains and count
    them, all starts at once (``pairs``: ``_board_pairs`` of ``lifted``, made once per frame).

    Four rounds of: each board detection takes its nearest candidate model point (within 1.5x its plane
    tolerance), each instance its nearest rail, and a weighted 2-D Procrustes fit of the board pose to
    them (an instance weighs a quarter of its support, as its origin on the rail line)."""
    ks, ms, js = pairs
    # in-plane points as complex numbers x + iy: a rotation is a product with exp(i yaw)
    yaw = np.array(yaws, float)
    origin = np.asarray(origins, float).reshape(-1, 2) @ np.array([1.0, 1j])
    n_hyp, n_inst = len(yaw), len(instances)
    P = lifted.p[ks, :2] @ np.array([1.0, 1j])
    Mb = ms @ np.array([1.0, 1j])
    new_group = np.r_[True, ks[1:] != ks[:-1]] if len(ks) else np.zeros(0, bool)
    starts, group = np.flatnonzero(new_group), np.cumsum(new_group) - 1
    tol = lifted.tol[ks[starts]] if lifted.tol is not None else np.full(len(starts), config.plane_gate)
    gate = 1.5 * tol
    c_inst = np.array([complex(*inst.c) for inst in instances], complex)
    reps = np.array([max(1, inst.support // 4) for inst in instances], float)
    kind_of = np.array([inst.kind for inst in instances], dtype=object)
    # (kind, rail) as one number, to count the distinct rails the placed instances take
    slot_base = np.array([0 if inst.kind == "nic_card" else 1000 for inst in instances], np.int64)
    first = np.zeros((n_hyp, len(starts)), np.int64)
    near = np.zeros((n_hyp, len(starts)), bool)
    for _ in range(4):
        rot = np.exp(1j * yaw)[:, None]
        # board detections: the nearest candidate of each (the first of equals), within its gate
        if len(ks):
            d = np.abs(Mb[None] * rot + origin[:, None] - P[None])
            dmin = np.minimum.reduceat(d, starts, axis=1)
            first = np.minimum.reduceat(
                np.where(d == dmin[:, group], np.arange(len(ks)), len(ks)), starts, axis=1
            )
            near = dmin < gate
        rail, t, psi, placed = _placements(
            instances, yaw, np.column_stack([origin.real, origin.imag]), config
        )
        # correspondences (model -> world) with weights: board members, then instance origins on their rail
        on_rail = np.zeros((n_hyp, n_inst), complex)
        for kind in KIND_RAILS:
            cols = kind_of == kind
            if cols.any():
                r = _rails(kind, config)
                on_rail[:, cols] = r.x[rail[:, cols]] + t[:, cols] + 1j * r.y[rail[:, cols]]
        src = np.concatenate([Mb[first], on_rail], 1)
        dst = np.concatenate([P[first], np.broadcast_to(c_inst, on_rail.shape)], 1)
        w = np.concatenate([near.astype(float), np.where(placed, reps, 0.0)], 1)
        n_members = near.sum(1)
        slots = np.sort(np.where(placed, slot_base + rail, -1), axis=1)
        n_slots = ((slots >= 0) & (np.diff(slots, axis=1, prepend=-1) != 0)).sum(1)
        wsum = w.sum(1)
        fit = (wsum >= 2) & ((n_members >= 2) | (n_slots >= 2))
        shift = ~fit & (wsum >= 1)
        wn = w / np.maximum(wsum, 1.0)[:, None]
        mc, dc = (wn * src).sum(1), (wn * dst).sum(1)
        # a fit: the rotation (angle of sum w conj(a) b) and translation of the Procrustes solution; a
        # shift: the mean offset
        yaw = np.where(fit, np.angle((w * np.conj(src - mc[:, None]) * (dst - dc[:, None])).sum(1)), yaw)
        origin = np.where(fit | shift, dc - np.exp(1j * yaw) * mc, origin)
    out = []
    for h in range(n_hyp):
        hyp = BoardHypothesis(float(yaw[h]), np.array([origin[h].real, origin[h].imag]))
        sel = first[h][near[h]]
        members = dict(zip(ks[sel].tolist(), js[sel].tolist(), strict=True))
        on, dropped = [], []
        for n, inst in enumerate(instances):
            if placed[h, n]:
                on.append(
                    Instance(
                        inst.kind,
                        inst.phi,
                        inst.c,
                        inst.members,
                        int(rail[h, n]),
                        float(t[h, n]),
                        float(psi[h, n]),
                    )
                )
            else:
                dropped.append(inst)
        # two instances on one rail: keep the better supported
        by_rail: dict[tuple[str, int | None], Instance] = {}
        for inst in sorted(on, key=lambda i: -i.support):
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
        out.append(hyp)
    return out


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
    if not cands:
        return None
    scored = _score_hypotheses(
        lifted,
        instances,
        np.array([y for _, y, _ in cands]),
        np.array([o for _, _, o in cands]),
        config,
        pairs,
    )
    best = max(scored, key=lambda h: h.score)
    pitches = np.array([0.040, -0.040, 0.041, -0.041])
    shifted = best.origin + pitches[:, None] * rot2(best.yaw)[:, 1]
    scored += _score_hypotheses(lifted, instances, np.full(len(pitches), best.yaw), shifted, config, pairs)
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
        sel = (lifted.cam == ci) & (lifted.kind == KIND_CODE["board"])  # only these share a board type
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
