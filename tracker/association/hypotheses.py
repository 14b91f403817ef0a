"""Board hypotheses: the Hough peaks refined on the detections they explain and scored, the rivals one
rail pitch away, and whether a rival is close enough to make the layout ambiguous."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from insertkit.calib.camera import CameraModel
from insertkit.tracker.association.hough import board_pairs, hough_peaks
from insertkit.tracker.association.instances import Instance
from insertkit.tracker.association.lifting import Lifted
from insertkit.tracker.association.rails import RAIL_PITCHES, placements, rails_of
from insertkit.tracker.association.visibility import missing_features, occluders
from insertkit.tracker.config import TrackerConfig
from insertkit.tracker.geometry import rot2
from insertkit.tracker.keypoints import KIND_RAILS
from insertkit.transforms import Mat4, make_T, rot_z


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


def score_hypotheses(
    lifted: Lifted,
    instances: Sequence[Instance],
    yaws: NDArray[np.float64],
    origins: NDArray[np.float64],
    config: TrackerConfig,
    pairs: tuple[NDArray[np.int64], NDArray[np.float64], NDArray[np.int64]],
) -> list[BoardHypothesis]:
    """Refine each start (``yaws`` (H,), ``origins`` (H, 2)) on the detections it explains and count
    them, all starts at once (``pairs``: ``board_pairs`` of ``lifted``, made once per frame).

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
        rail, t, psi, placed = placements(instances, yaw, np.column_stack([origin.real, origin.imag]), config)
        # correspondences (model -> world) with weights: board members, then instance origins on their rail
        on_rail = np.zeros((n_hyp, n_inst), complex)
        for kind in KIND_RAILS:
            cols = kind_of == kind
            if cols.any():
                r = rails_of(kind, config)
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
    features it predicts in plain view that no detection shows (``missing_features``): what separates a board
    shifted by one rail from the true one when both explain every detection."""
    pairs = board_pairs(lifted)
    cands = hough_peaks(lifted, instances, config, pairs=pairs)
    if not cands:
        return None
    scored = score_hypotheses(
        lifted,
        instances,
        np.array([y for _, y, _ in cands]),
        np.array([o for _, _, o in cands]),
        config,
        pairs,
    )
    best = max(scored, key=lambda h: h.score)
    pitches = np.array([p * sign for p in RAIL_PITCHES for sign in (1.0, -1.0)])  # 40, -40, 41, -41 mm
    shifted = best.origin + pitches[:, None] * rot2(best.yaw)[:, 1]
    scored += score_hypotheses(lifted, instances, np.full(len(pitches), best.yaw), shifted, config, pairs)
    if views is not None:
        hulls = occluders(instances, views, config)
        for h, miss in zip(scored, missing_features(scored, lifted, views, hulls, config), strict=True):
            h.missing = miss
            h.score -= config.missing_weight * h.missing
    best = max(scored, key=lambda h: h.score)
    best.rivals = [h for h in scored if h is not best]
    return best


def assignment(h: BoardHypothesis) -> dict[tuple[str, int | None], frozenset[int]]:
    """Which detections each (kind, rail) got: two hypotheses disagree where these differ."""
    return {(i.kind, i.rail): frozenset(int(m) for m in i.members) for i in h.instances}


def ambiguous_rivals(
    best: BoardHypothesis, config: TrackerConfig, module: tuple[str, int] | None = None
) -> list[BoardHypothesis]:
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
