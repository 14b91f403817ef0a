"""Component instances: a multi-instance RANSAC of one kind's rigid in-plane pose over the lifted
detections (the package docstring, step 2)."""

from __future__ import annotations

from dataclasses import dataclass
from functools import cache

import numpy as np
from numpy.typing import NDArray

from insertkit.tracker.association.lifting import Lifted
from insertkit.tracker.association.tables import KIND_CODE, TABLES
from insertkit.tracker.config import TrackerConfig
from insertkit.tracker.geometry import rigid_2d, rot2, wrap_angle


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
    """Multi-instance RANSAC of one component kind's rigid in-plane pose (see the package docstring)."""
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
