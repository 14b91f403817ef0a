"""AIC challenge scoring of one trial, as pure functions.

Mirrors ``aic_scoring/src/ScoringTier2.cc`` (qualification scorer, intrinsic-dev/aic HEAD db40abc) as
summarised in ``shared/reference/aic_task_board.md`` section 4. Everything here is a pure function of a
:class:`TrialTrace` (SI units, world = ``aic_world`` axes); nothing reads the simulator, so the same code
scores a MuJoCo rollout, a replayed log or a hand-made test trace.

Total = Tier 1 + Tier 2 (bonuses + penalties) + Tier 3, at most 1 + 12 + 6 + 6 + 75 = 100.

Documented choices where the reference leaves room (each marked ``CHOICE`` below):

* No task end (the policy did not return success=True) scores Tier 3 = 0 whatever the insertion event
  was, as upstream does (section 0: "Tier 3 plus every Tier-2 bonus scores 0").
* Smoothness with zero counted windows (never moved faster than 0.01 m/s, or fewer than 15 velocity
  samples) scores :data:`SMOOTHNESS_NO_WINDOW_SCORE` = 0.0, as upstream does.
* Entrance depth is the per-plug constant (45.8 / 15.64 mm), not the entrance-minus-port z of the frames
  (upstream uses the frames; the two agree on a level board).

Upstream conventions kept where a plain-words summary could read differently:

* A smoothness window counts when the speed of its centre sample exceeds 0.01 m/s (not the window mean).
* Force time: a sample above 20 N adds the gap since the previous sample (t[i] - t[i-1]).
* Partial-insertion depth still to go is the world-z difference tip - port bottom.

One idea in one file (about 500 lines): the challenge's scoring of one trial, tier by tier, kept in one
place so it reads against the engine's scorer.
"""

from __future__ import annotations

import enum
import math
from dataclasses import asdict, dataclass
from typing import Any, Literal

import numpy as np
from numpy.lib.stride_tricks import sliding_window_view

from insertkit.board.depths import ENTRANCE_DEPTH

# --------------------------------------------------------------------------------------------------
# Rule constants. Each cites the rule in aic_task_board.md section 4 (and ScoringTier2.cc).
# --------------------------------------------------------------------------------------------------

# Tier 1
TIER1_POLICY_OK = 1.0  # Tier 1: 1 point when the policy ran (model valid, no crash).

# Tier 3: full insertion
FULL_INSERTION_SCORE = 75.0  # Full insertion event on the correct port: 75 (kInsertionCompletionScore).
WRONG_PORT_SCORE = -12.0  # Insertion event on a wrong port: -12, and it cancels every Tier-2 bonus.

# Tier 3: partial insertion
PARTIAL_MIN_SCORE = 38.0  # Partial insertion starts at 38 (just inside the entrance plane).
PARTIAL_RANGE_SCORE = 12.0  # ... and rises by up to 12 (to 50) at the port bottom.
PARTIAL_XY_TOL_M = 0.005  # |dx| and |dy| tip-to-port (world axes) must both be < 5 mm.
PARTIAL_BELOW_PORT_TOL_M = 0.010  # Tip z must stay above port z - 10 mm (numerical slack past the bottom).
# Entrance depths (SFP 45.8 mm, SC 15.64 mm): board's, `insertkit.board.depths.ENTRANCE_DEPTH`.

# Tier 3: proximity
PROXIMITY_MAX_SCORE = 25.0  # Proximity: 25 while d <= entrance_depth ...
PROXIMITY_RADIUS_FRACTION = 0.5  # ... falling linearly to 0 at entrance_depth + 0.5 * d0.

# Tier 2: duration
DURATION_MAX_SCORE = 12.0  # Duration bonus: 12 at <= 5 s ...
DURATION_FAST_S = 5.0  # ... (full marks up to 5 s from goal acceptance to the success result) ...
DURATION_SLOW_S = 60.0  # ... falling linearly to 0 at >= 60 s.

# Tier 2: smoothness
SMOOTHNESS_MAX_SCORE = 6.0  # Smoothness bonus 0..6 = 6 * (1 - J / 50).
JERK_ZERO_SCORE_M_S3 = 50.0  # Time-weighted mean jerk at which smoothness reaches 0 (kMaxJerkValue).
JERK_WINDOW_SAMPLES = 15  # Each 15-sample window of tcp_velocity gets a quadratic fit (~30 ms at 500 Hz).
JERK_MIN_SPEED_M_S = 0.01  # Only windows with |v| > 0.01 m/s (at the window's centre sample) count.
# CHOICE: score when no window counts; upstream returns 0.0 ("insufficient samples"), the lead chose 6.0.
SMOOTHNESS_NO_WINDOW_SCORE = 0.0  # AIC ScoringTier2: no counted window (never moved) earns no smoothness

# Tier 2: efficiency
EFFICIENCY_MAX_SCORE = 6.0  # Efficiency bonus: 6 when TCP path length L <= d0 ...
EFFICIENCY_SLACK_M = 1.0  # ... falling linearly to 0 at L >= d0 + 1 m.

# Tier 2: penalties (do not need task end or Tier 3 > 0)
FORCE_THRESHOLD_N = 20.0  # Force penalty counts time with |F| (tared, force only) above 20 N ...
FORCE_MAX_TIME_S = 1.0  # ... and applies when that cumulative time exceeds 1 s.
FORCE_PENALTY = -12.0  # Force penalty: -12.
CONTACT_PENALTY = -24.0  # Any off-limit robot contact (task_board, enclosure, walls): -24.

Tier3Kind = Literal["full", "wrong_port", "partial", "proximity", "no_task_end"]


class InsertionOutcome(str, enum.Enum):
    """Which full-insertion event (``/scoring/insertion_event``) fired during the trial, if any."""

    NONE = "none"
    CORRECT = "correct"
    WRONG = "wrong"


def insertion_outcome(fired: object | None, target: object) -> InsertionOutcome:
    """Which outcome an insertion event is: ``fired`` names the port whose event fired (None: none did),
    ``target`` the task's port, in the same form (a ``(module, port)`` pair or a ``"module/port"`` name).
    An event on any other port of the plug's type is the wrong port."""
    if fired is None:
        return InsertionOutcome.NONE
    return InsertionOutcome.CORRECT if fired == target else InsertionOutcome.WRONG


# --------------------------------------------------------------------------------------------------
# Input validation helpers: bad input raises ValueError naming the field and what would be right.
# --------------------------------------------------------------------------------------------------


def _finite_scalar(name: str, value: Any, *, nonneg: bool = False) -> float:
    try:
        x = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a real number, got {value!r}") from None
    if not math.isfinite(x):
        raise ValueError(f"{name} must be finite, got {x}")
    if nonneg and x < 0.0:
        raise ValueError(f"{name} must be >= 0, got {x}")
    return x


def _finite_array(name: str, value: Any) -> np.ndarray:
    try:
        a = np.array(value, dtype=float)  # copy: a frozen trace must not alias caller arrays
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be numeric array-like, got {type(value).__name__}") from None
    if not np.all(np.isfinite(a)):
        raise ValueError(f"{name} must contain only finite values (found NaN or inf)")
    return a


def _vec3(name: str, value: Any) -> np.ndarray:
    a = _finite_array(name, value)
    if a.shape != (3,):
        raise ValueError(f"{name} must have shape (3,) (a world-frame xyz point in m), got {a.shape}")
    return a


def _samples3(name: str, value: Any, n: int | None = None) -> np.ndarray:
    a = _finite_array(name, value)
    if a.size == 0:
        a = a.reshape(0, 3)
    if a.ndim != 2 or a.shape[1] != 3:
        raise ValueError(f"{name} must have shape (N, 3), got {a.shape}")
    if n is not None and a.shape[0] != n:
        raise ValueError(f"{name} must have one row per timestamp ({n} rows), got {a.shape[0]}")
    return a


def _times(name: str, value: Any) -> np.ndarray:
    a = _finite_array(name, value)
    if a.ndim != 1:
        raise ValueError(f"{name} must be a 1-D array of timestamps in s, got shape {a.shape}")
    if a.size > 1 and not np.all(np.diff(a) > 0.0):
        raise ValueError(f"{name} must be strictly increasing (drop duplicate stamps, sort by time)")
    return a


# --------------------------------------------------------------------------------------------------
# The trace
# --------------------------------------------------------------------------------------------------


def entrance_depth_m(plug_type: str) -> float:
    """Entrance depth (entrance frame to port-bottom frame) in m for plug type ``"sfp"`` or ``"sc"``."""
    key = plug_type.lower() if isinstance(plug_type, str) else plug_type
    if key not in ENTRANCE_DEPTH:
        raise ValueError(f"plug_type must be one of {sorted(ENTRANCE_DEPTH)}, got {plug_type!r}")
    return ENTRANCE_DEPTH[key]


@dataclass(frozen=True, eq=False)
class TrialTrace:
    """Everything needed to score one trial (SI units, world axes). Validated and copied on creation.

    ``world_p_port_end`` is the port (bottom) frame origin and ``world_p_entrance_end`` the port entrance
    frame origin, both at task end; ``world_p_tip_end`` is the plug tip frame origin at task end.
    ``d0_m`` is the tip-to-port-bottom distance at task start. ``duration_s`` runs from goal acceptance to
    the success result. ``force`` is the tared force (raw - fts_tare_offset), force part only.
    """

    plug_type: str
    policy_ok: bool
    success_returned: bool
    duration_s: float
    d0_m: float
    world_p_tip_end: np.ndarray
    world_p_port_end: np.ndarray
    world_p_entrance_end: np.ndarray
    insertion: InsertionOutcome | str | None
    t_vel: np.ndarray
    tcp_vel: np.ndarray
    tcp_pos: np.ndarray
    t_force: np.ndarray
    force: np.ndarray
    off_limit_contact: bool = False

    def __post_init__(self) -> None:
        # Frozen dataclass: normalise fields through object.__setattr__ once, here.
        def put(name: str, value: Any) -> None:
            object.__setattr__(self, name, value)

        entrance_depth_m(self.plug_type)  # raises on an unknown plug type
        put("plug_type", self.plug_type.lower())
        put("policy_ok", bool(self.policy_ok))
        put("success_returned", bool(self.success_returned))
        put("off_limit_contact", bool(self.off_limit_contact))
        put("duration_s", _finite_scalar("duration_s", self.duration_s, nonneg=True))
        put("d0_m", _finite_scalar("d0_m", self.d0_m, nonneg=True))
        for name in ("world_p_tip_end", "world_p_port_end", "world_p_entrance_end"):
            put(name, _vec3(name, getattr(self, name)))
        put("insertion", _insertion(self.insertion))
        t_vel = _times("t_vel", self.t_vel)
        put("t_vel", t_vel)
        put("tcp_vel", _samples3("tcp_vel", self.tcp_vel, t_vel.shape[0]))
        put("tcp_pos", _samples3("tcp_pos", self.tcp_pos))
        t_force = _times("t_force", self.t_force)
        put("t_force", t_force)
        put("force", _samples3("force", self.force, t_force.shape[0]))
        for name in ("t_vel", "tcp_vel", "tcp_pos", "t_force", "force"):
            getattr(self, name).setflags(write=False)  # keep the frozen trace actually immutable


def _insertion(value: InsertionOutcome | str | None) -> InsertionOutcome:
    if value is None:
        return InsertionOutcome.NONE
    try:
        return InsertionOutcome(value)
    except ValueError:
        allowed = [o.value for o in InsertionOutcome]
        raise ValueError(f"insertion must be one of {allowed} or None, got {value!r}") from None


# --------------------------------------------------------------------------------------------------
# Tier 3
# --------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Tier3Result:
    """Tier 3 score and which branch produced it.

    ``depth_remaining_m`` is set for ``"partial"``, ``distance_m`` (tip to port bottom) for
    ``"proximity"``; both are None otherwise.
    """

    score: float
    kind: Tier3Kind
    depth_remaining_m: float | None = None
    distance_m: float | None = None


def _linear_down(x: float, full_at: float, zero_at: float, max_score: float) -> float:
    """``max_score`` for x <= full_at, 0 for x >= zero_at, linear in between (CalculateInverseProportional).

    The ``>= zero_at`` test comes first, as upstream, so a zero-width ramp gives 0 at the edge.
    """
    if x >= zero_at:
        return 0.0
    if x <= full_at:
        return max_score
    return max_score * (zero_at - x) / (zero_at - full_at)


def partial_insertion(
    world_p_tip: Any, world_p_port: Any, world_p_entrance: Any, entrance_depth: float
) -> Tier3Result | None:
    """Partial-insertion score (38..50) if the tip is inside the port box at task end, else None.

    The box is in world axes, not the port frame: |dx|, |dy| < 5 mm between tip and port bottom, tip z
    below the entrance z, tip z above port z - 10 mm. ``depth_remaining`` is the world-z distance still to
    go to the port bottom, clipped to [0, entrance_depth] (past the bottom counts as fully in).
    """
    tip = _vec3("world_p_tip", world_p_tip)
    port = _vec3("world_p_port", world_p_port)
    entrance = _vec3("world_p_entrance", world_p_entrance)
    depth = _finite_scalar("entrance_depth", entrance_depth)
    if depth <= 0.0:
        raise ValueError(f"entrance_depth must be > 0 m, got {depth}")
    inside = (
        abs(tip[0] - port[0]) < PARTIAL_XY_TOL_M
        and abs(tip[1] - port[1]) < PARTIAL_XY_TOL_M
        and tip[2] < entrance[2]
        and tip[2] - port[2] > -PARTIAL_BELOW_PORT_TOL_M
    )
    if not inside:
        return None
    remaining = float(np.clip(tip[2] - port[2], 0.0, depth))
    score = PARTIAL_MIN_SCORE + PARTIAL_RANGE_SCORE * (1.0 - remaining / depth)
    return Tier3Result(score=score, kind="partial", depth_remaining_m=remaining)


def proximity_score(distance_m: float, d0_m: float, entrance_depth: float) -> float:
    """Proximity score 0..25: 25 for d <= entrance_depth, linear to 0 at entrance_depth + 0.5 * d0."""
    d = _finite_scalar("distance_m", distance_m, nonneg=True)
    d0 = _finite_scalar("d0_m", d0_m, nonneg=True)
    depth = _finite_scalar("entrance_depth", entrance_depth, nonneg=True)
    radius = PROXIMITY_RADIUS_FRACTION * d0
    return _linear_down(d, depth, depth + radius, PROXIMITY_MAX_SCORE)


def tier3_score(trace: TrialTrace) -> Tier3Result:
    """Tier 3 (task success): full / wrong port / partial / proximity, in that precedence.

    CHOICE (upstream and section 0): without a task end (success not returned) Tier 3 is 0, even when an
    insertion event fired.
    """
    if not trace.success_returned:
        return Tier3Result(score=0.0, kind="no_task_end")
    if trace.insertion is InsertionOutcome.CORRECT:
        return Tier3Result(score=FULL_INSERTION_SCORE, kind="full")
    if trace.insertion is InsertionOutcome.WRONG:
        return Tier3Result(score=WRONG_PORT_SCORE, kind="wrong_port")
    depth = entrance_depth_m(trace.plug_type)
    partial = partial_insertion(
        trace.world_p_tip_end, trace.world_p_port_end, trace.world_p_entrance_end, depth
    )
    if partial is not None:
        return partial
    distance = float(np.linalg.norm(trace.world_p_tip_end - trace.world_p_port_end))
    return Tier3Result(
        score=proximity_score(distance, trace.d0_m, depth), kind="proximity", distance_m=distance
    )


# --------------------------------------------------------------------------------------------------
# Tier 2 bonuses
# --------------------------------------------------------------------------------------------------


def duration_score(duration_s: float) -> float:
    """Duration bonus 0..12: 12 at <= 5 s, linear to 0 at >= 60 s."""
    d = _finite_scalar("duration_s", duration_s, nonneg=True)
    return _linear_down(d, DURATION_FAST_S, DURATION_SLOW_S, DURATION_MAX_SCORE)


def jerk_windows(t: Any, v: Any) -> tuple[np.ndarray, np.ndarray]:
    """Jerk norm (m/s^3) and duration (s) of every counted 15-sample window of TCP linear velocity.

    Each window of 15 consecutive samples gets a per-axis least-squares fit v(tau) = c0 + c1 tau + c2 tau^2
    (tau = time from the centre sample); jerk = 2 * c2. A window counts when the speed at its centre
    sample exceeds 0.01 m/s, as upstream gates it, so standing still does not dilute the mean. The weight
    is the window's duration (first to last stamp), so non-uniform timestamps are handled.
    """
    t = _times("t", t)
    v = _samples3("v", v, t.shape[0])
    n, w, k = t.shape[0], JERK_WINDOW_SAMPLES, JERK_WINDOW_SAMPLES // 2
    if n < w:
        return np.zeros(0), np.zeros(0)
    counted = np.linalg.norm(v[k : n - k], axis=1) > JERK_MIN_SPEED_M_S
    tw = sliding_window_view(t, w)[counted]  # (m, w)
    vw = sliding_window_view(v, w, axis=0)[counted]  # (m, 3, w)
    if tw.shape[0] == 0:
        return np.zeros(0), np.zeros(0)
    span = tw[:, -1] - tw[:, 0]
    half = 0.5 * span
    # Scale tau to ~[-1, 1] so the 3x3 normal equations stay well conditioned (raw tau^4 ~ 1e-8 s^4).
    s = (tw - tw[:, k : k + 1]) / half[:, None]
    basis = np.stack([np.ones_like(s), s, s * s], axis=-1)  # (m, w, 3)
    ata = np.einsum("mwi,mwj->mij", basis, basis)
    # c2 ignores a constant offset; removing the centre sample makes a constant velocity give exactly 0.
    atv = np.einsum("mwi,maw->mia", basis, vw - vw[:, :, k : k + 1])  # (m, 3 coeffs, 3 axes)
    coef = np.linalg.solve(ata, atv)
    c2 = coef[:, 2, :] / (half * half)[:, None]  # undo the tau scaling: c2 = c2_s / h^2
    return np.linalg.norm(2.0 * c2, axis=1), span


def smoothness_jerk(t: Any, v: Any) -> float:
    """Time-weighted mean jerk J (m/s^3) over counted windows; 0.0 when no window counts.

    0.0 for "no window" is only a neutral value; use :func:`jerk_windows` to tell it apart from a truly
    jerk-free motion (``score_trial`` does, and applies :data:`SMOOTHNESS_NO_WINDOW_SCORE`).
    """
    return _weighted_mean(*jerk_windows(t, v))


def _weighted_mean(jerk: np.ndarray, weight: np.ndarray) -> float:
    return float(np.sum(jerk * weight) / np.sum(weight)) if jerk.size else 0.0


def smoothness_score(jerk_m_s3: float) -> float:
    """Smoothness bonus 6 * (1 - J / 50), clipped to [0, 6]."""
    j = _finite_scalar("jerk_m_s3", jerk_m_s3, nonneg=True)
    return _linear_down(j, 0.0, JERK_ZERO_SCORE_M_S3, SMOOTHNESS_MAX_SCORE)


def path_length(pos: Any) -> float:
    """Polyline length (m) of TCP positions (N, 3) over the whole episode; 0 for fewer than 2 samples."""
    p = _samples3("pos", pos)
    if p.shape[0] < 2:
        return 0.0
    return float(np.sum(np.linalg.norm(np.diff(p, axis=0), axis=1)))


def efficiency_score(path_length_m: float, d0_m: float) -> float:
    """Efficiency bonus 0..6: 6 for L <= d0, linear to 0 at L >= d0 + 1 m."""
    length = _finite_scalar("path_length_m", path_length_m, nonneg=True)
    d0 = _finite_scalar("d0_m", d0_m, nonneg=True)
    return _linear_down(length, d0, d0 + EFFICIENCY_SLACK_M, EFFICIENCY_MAX_SCORE)


# --------------------------------------------------------------------------------------------------
# Tier 2 penalties
# --------------------------------------------------------------------------------------------------


def force_time_above(t: Any, f: Any, threshold: float = FORCE_THRESHOLD_N) -> float:
    """Cumulative time (s) with |F| > threshold, from sample stamps.

    Upstream convention: sample i (i >= 1) above the threshold adds t[i] - t[i-1], the gap since the
    previous sample; the first sample adds nothing. Bursts add up (cumulative, not continuous).
    """
    t = _times("t", t)
    f = _samples3("f", f, t.shape[0])
    thr = _finite_scalar("threshold", threshold, nonneg=True)
    if t.shape[0] < 2:
        return 0.0
    above = np.linalg.norm(f[1:], axis=1) > thr
    return float(np.sum(np.diff(t)[above]))


def force_penalty(time_above_s: float) -> float:
    """-12 when the cumulative time above 20 N exceeds 1 s, else 0."""
    x = _finite_scalar("time_above_s", time_above_s, nonneg=True)
    return FORCE_PENALTY if x > FORCE_MAX_TIME_S else 0.0


def contact_penalty(off_limit_contact: bool) -> float:
    """-24 when any off-limit robot contact happened, else 0."""
    return CONTACT_PENALTY if bool(off_limit_contact) else 0.0


# --------------------------------------------------------------------------------------------------
# Whole trial
# --------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class ScoreBreakdown:
    """Per-category trial score plus the measured quantities behind it (JSON-ready via ``to_dict``)."""

    tier1: float
    duration: float
    smoothness: float
    efficiency: float
    force_penalty: float
    contact_penalty: float
    tier2: float
    tier3: float
    tier3_kind: Tier3Kind
    total: float
    jerk_m_s3: float
    path_length_m: float
    force_time_above_s: float
    jerk_windows_counted: int = 0
    bonuses_awarded: bool = False
    tier3_depth_remaining_m: float | None = None
    tier3_distance_m: float | None = None

    def to_dict(self) -> dict[str, Any]:
        """Plain-Python dict (floats, ints, str, None) for ``json.dump``."""
        return asdict(self)


def score_trial(trace: TrialTrace) -> ScoreBreakdown:
    """Score one trial: Tier 1 + Tier 2 (bonuses + penalties) + Tier 3.

    Bonuses (duration, smoothness, efficiency) need a task end (success returned) and Tier 3 > 0, so a
    wrong port (-12) cancels them; the force and contact penalties always apply. Tier 1 does not gate the
    other tiers (a crashed policy cannot return success, so it only keeps its penalties anyway).
    """
    tier1 = TIER1_POLICY_OK if trace.policy_ok else 0.0
    t3 = tier3_score(trace)

    jerk, weight = jerk_windows(trace.t_vel, trace.tcp_vel)
    jerk_mean = _weighted_mean(jerk, weight)
    length = path_length(trace.tcp_pos)
    t_above = force_time_above(trace.t_force, trace.force)

    bonuses = trace.success_returned and t3.score > 0.0
    if bonuses:
        duration = duration_score(trace.duration_s)
        smooth = smoothness_score(jerk_mean) if jerk.size else SMOOTHNESS_NO_WINDOW_SCORE
        efficiency = efficiency_score(length, trace.d0_m)
    else:
        duration = smooth = efficiency = 0.0
    f_pen = force_penalty(t_above)
    c_pen = contact_penalty(trace.off_limit_contact)
    tier2 = duration + smooth + efficiency + f_pen + c_pen
    return ScoreBreakdown(
        tier1=tier1,
        duration=duration,
        smoothness=smooth,
        efficiency=efficiency,
        force_penalty=f_pen,
        contact_penalty=c_pen,
        tier2=tier2,
        tier3=t3.score,
        tier3_kind=t3.kind,
        total=tier1 + tier2 + t3.score,
        jerk_m_s3=jerk_mean,
        path_length_m=length,
        force_time_above_s=t_above,
        jerk_windows_counted=int(jerk.size),
        bonuses_awarded=bool(bonuses),
        tier3_depth_remaining_m=t3.depth_remaining_m,
        tier3_distance_m=t3.distance_m,
    )
