"""The board pose's generalized Hough transform over (yaw, x, y): board features and component
instances vote for the board origins that explain them (the package docstring, step 3)."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from functools import cache

import numpy as np
from numpy.typing import NDArray

from insertkit.tracker.association.instances import Instance
from insertkit.tracker.association.lifting import Lifted
from insertkit.tracker.association.rails import rail_segments, yaw_limit
from insertkit.tracker.association.tables import TABLES
from insertkit.tracker.config import TrackerConfig
from insertkit.tracker.geometry import wrap_angle
from insertkit.tracker.keypoints import KIND_RAILS


def board_pairs(lifted: Lifted) -> tuple[NDArray[np.int64], NDArray[np.float64], NDArray[np.int64]]:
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
    # per component kind, R(yaw) @ the rail-segment origins (``rail_segments``): x and y, (Y, S) each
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
        seg = rail_segments(kind, config, b / 2)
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


def hough_peaks(
    lifted: Lifted,
    instances: Sequence[Instance],
    config: TrackerConfig,
    top: int = 8,
    pairs: tuple[NDArray[np.int64], NDArray[np.float64], NDArray[np.int64]] | None = None,
) -> list[tuple[float, float, NDArray[np.float64]]]:
    """Peaks of the (yaw, x, y) vote array for the board origin (see the package docstring)."""
    g = _hough_grid(config)
    nx, ny, n_yaw = g.nx, g.ny, len(g.yaws)
    size = nx * ny * n_yaw
    ks, ms, _ = pairs if pairs is not None else board_pairs(lifted)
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
        hit: NDArray[np.uint8] = np.zeros(size, np.uint8)
        for bit, inst in enumerate(instances[start : start + 8]):
            psi = wrap_angle(inst.phi - g.yaws)
            yi = np.flatnonzero(np.abs(psi) <= yaw_limit(inst.kind, config) + config.yaw_margin)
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
