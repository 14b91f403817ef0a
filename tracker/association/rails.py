"""The rails in the board frame: where a component of each kind stands on each rail, which rail an
instance is on under a board pose, and the rail pitches (from the CAD, board/cad.py)."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from functools import cache
from itertools import pairwise

import numpy as np
from numpy.typing import NDArray

from insertkit.board.cad import NIC_RAIL_Y, SC_RAIL_Y
from insertkit.tracker.association.instances import Instance
from insertkit.tracker.config import TrackerConfig
from insertkit.tracker.geometry import wrap_angle
from insertkit.tracker.keypoints import KIND_RAILS, board_T_component


def rail_pitch(rail_y: Sequence[float]) -> float:
    """The spacing of equally spaced rails (m), to the micron: the CAD gives rail positions to 0.1 mm, and
    the rounding makes it the same float as the literal (0.040, not 0.04000000000000001)."""
    steps = {round(b - a, 6) for a, b in pairwise(rail_y)}
    if len(steps) != 1:
        raise ValueError(f"rails at {tuple(rail_y)} are not equally spaced: {sorted(steps)}")
    return steps.pop()


#: The board's two rail pitches (NIC cards 40 mm, SC ports 41 mm): a board moved by one of them along its
#: y axis explains a view that sees no board corner and no end of the rail row as well as the true one.
RAIL_PITCHES = (rail_pitch(NIC_RAIL_Y), rail_pitch(SC_RAIL_Y))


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
def rails_of(kind: str, config: TrackerConfig) -> _Rails:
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


def yaw_limit(kind: str, config: TrackerConfig) -> float:
    return config.nic_yaw_limit if kind == "nic_card" else 3.0 * config.sc_yaw_sigma


def placements(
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
        r = rails_of(kind, config)
        off = np.abs(qy[:, cols, None] - r.y)  # (H, n, rails)
        i = np.argmin(off, axis=2)
        tk = qx[:, cols] - r.x[i]
        rail[:, cols], t[:, cols] = i, tk
        ok[:, cols] = (
            (np.take_along_axis(off, i[..., None], 2)[..., 0] < config.rail_gate)
            & (r.t_min[i] <= tk)
            & (tk <= r.t_max[i])
            & (np.abs(psi[:, cols]) <= yaw_limit(kind, config) + config.yaw_margin)
        )
    return rail, t, psi, ok


def place_on_rail(
    inst: Instance, yaw: float, origin: NDArray[np.float64], config: TrackerConfig
) -> tuple[int, float, float, bool]:
    """(rail, t, psi, ok) of an instance under a board pose: its nearest rail of the kind."""
    rail, t, psi, ok = placements([inst], np.array([yaw]), np.asarray(origin, float)[None], config)
    return int(rail[0, 0]), float(t[0, 0]), float(psi[0, 0]), bool(ok[0, 0])


def rail_segments(kind: str, config: TrackerConfig, step: float) -> NDArray[np.float64]:
    """Board-frame origins of a component of ``kind`` on each of its rails over the translation limits."""
    out = []
    for i, rail in enumerate(KIND_RAILS[kind]):
        lim = config.limits.for_rail(rail)
        ts = np.arange(
            lim.min_translation - config.limit_margin, lim.max_translation + config.limit_margin, step
        )
        out.append(_rail_origin(kind, i)[None] + np.column_stack([ts, np.zeros_like(ts)]))
    return np.concatenate(out)
