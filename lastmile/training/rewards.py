"""Reward labelling of recorded transitions (demonstrations, online rollouts), for training only.

The same reward as `insertkit.sim.env.LastMileEnv`: potential-based shaping Phi(s') - Phi(s) - c with the
funnel potential `insertkit.sim.env.funnel_potential` of the privileged plug-tip pose in the port frame,
plus a terminal term on the final transition. The terminal term is the env's insertion bonus (+75 in
the target port, -12 in another) or, when given, the episode's Tier 3 score. Privileged inputs are read
here and nowhere on the observation path.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray

from insertkit.api import PLUG_INDEX
from insertkit.board.depths import ENTRANCE_DEPTH
from insertkit.sim.env import FunnelParams, LastMileConfig, funnel_potential

INSERTIONS = ("none", "correct", "wrong")
PLUG_TYPES = {i: name for name, i in PLUG_INDEX.items()}  # observation index -> plug type


def shaped_rewards(potentials: ArrayLike, step_cost: float) -> NDArray[np.float64]:
    """r_t = Phi_{t+1} - Phi_t - c for T+1 potentials (T transitions)."""
    phi = np.asarray(potentials, dtype=float).reshape(-1)
    if phi.size < 2 or not np.all(np.isfinite(phi)):
        raise ValueError(f"need at least 2 finite potentials (one per state of the episode), got {phi.size}")
    return np.diff(phi) - float(step_cost)


def potentials(
    tip_in_port: Sequence[ArrayLike], entrance_depth: float, funnel: FunnelParams | None = None
) -> NDArray[np.float64]:
    """Phi of each privileged tip pose (4x4, port frame) of an episode's states."""
    return np.array([funnel_potential(np.asarray(T), entrance_depth, funnel) for T in tip_in_port])


def terminal_bonus(insertion: str, config: LastMileConfig | None = None) -> float:
    """The env's terminal reward for an insertion result ('none', 'correct', 'wrong')."""
    cfg = config or LastMileConfig()
    if insertion not in INSERTIONS:
        raise ValueError(f"insertion must be one of {INSERTIONS}, got {insertion!r}")
    return {"none": 0.0, "correct": cfg.success_bonus, "wrong": cfg.wrong_port_bonus}[insertion]


def label_episode(
    tip_in_port: Sequence[ArrayLike],
    entrance_depth: float,
    insertion: str,
    config: LastMileConfig | None = None,
    terminal_score: float | None = None,
) -> tuple[NDArray[np.float32], NDArray[np.bool_]]:
    """(rewards (T,), terminated (T,)) of an episode with T+1 recorded states.

    The last transition is terminal iff an insertion event happened (`insertion` != 'none'); it gets the
    env's bonus, or `terminal_score` (e.g. the trial's Tier 3 score) instead when given. A truncated
    episode (time cap, no event) is not terminal, so its last state is bootstrapped."""
    cfg = config or LastMileConfig()
    r = shaped_rewards(potentials(tip_in_port, entrance_depth, cfg.funnel), cfg.step_cost)
    bonus = terminal_bonus(insertion, cfg)  # validates `insertion`
    r[-1] += bonus if terminal_score is None else float(terminal_score)
    terminated = np.zeros(r.size, bool)
    terminated[-1] = insertion != "none"
    return r.astype(np.float32), terminated


def label_transitions(
    tip_in_port: ArrayLike,
    next_tip_in_port: ArrayLike,
    plug_type: ArrayLike,
    terminal_insertion: Sequence[str],
    terminated: ArrayLike,
    config: LastMileConfig | None = None,
) -> NDArray[np.float32]:
    """Rewards of N independent transitions (e.g. a demonstration shard): Phi(s') - Phi(s) - c, plus the
    terminal bonus of `terminal_insertion[i]` where `terminated[i]`. `plug_type` is the observation's
    index (0 sfp, 1 sc), which fixes the entrance depth."""
    cfg = config or LastMileConfig()
    tips, nexts = np.asarray(tip_in_port, float), np.asarray(next_tip_in_port, float)
    plugs = np.asarray(plug_type).reshape(-1)
    done = np.asarray(terminated, bool).reshape(-1)
    n = plugs.size
    if tips.shape != (n, 4, 4) or nexts.shape != (n, 4, 4) or done.size != n or len(terminal_insertion) != n:
        raise ValueError(
            f"label_transitions needs N poses (N, 4, 4), N plug types, N flags and N insertions; got "
            f"{tips.shape}, {nexts.shape}, {n}, {done.size}, {len(terminal_insertion)}"
        )
    depth = np.array([ENTRANCE_DEPTH[PLUG_TYPES[int(p)]] for p in plugs])
    r = np.array(
        [
            funnel_potential(b, e, cfg.funnel) - funnel_potential(a, e, cfg.funnel) - cfg.step_cost
            for a, b, e in zip(tips, nexts, depth, strict=True)
        ]
    )
    r += np.array(
        [terminal_bonus(s, cfg) if d else 0.0 for s, d in zip(terminal_insertion, done, strict=True)]
    )
    return r.astype(np.float32)
