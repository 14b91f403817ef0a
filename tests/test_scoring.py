"""Unit tests for insertkit.scoring with hand-computed expected values for every branch."""

from __future__ import annotations

import dataclasses
import json
import subprocess
import sys

import numpy as np
import pytest

from insertkit import scoring as sc

SFP = 0.0458  # SFP entrance depth (m), section 4
SC_DEPTH = 0.01564  # SC entrance depth (m)
PORT = np.array([0.0, 0.0, 0.0])  # port (bottom) frame origin, world; origin keeps the arithmetic exact


def _const_vel(n: int = 500, dt: float = 0.002, v=(0.05, 0.02, 0.0)) -> tuple[np.ndarray, np.ndarray]:
    t = np.arange(n) * dt
    return t, np.tile(np.asarray(v, dtype=float), (n, 1))


def make_trace(**overrides) -> sc.TrialTrace:
    """A perfect SFP trial (100 points) unless fields are overridden."""
    t_vel, tcp_vel = _const_vel()
    t_force = np.arange(100) * 0.01
    fields = dict(
        plug_type="sfp",
        policy_ok=True,
        success_returned=True,
        duration_s=4.0,
        d0_m=0.2,
        world_p_tip_end=PORT.copy(),
        world_p_port_end=PORT.copy(),
        world_p_entrance_end=PORT + np.array([0.0, 0.0, SFP]),
        insertion="correct",
        t_vel=t_vel,
        tcp_vel=tcp_vel,
        # Straight 0.15 m descent: L = 0.15 <= d0 = 0.2, full efficiency.
        tcp_pos=np.linspace([0.0, 0.0, 0.2], [0.0, 0.0, 0.05], 50),
        t_force=t_force,
        force=np.zeros((100, 3)),
        off_limit_contact=False,
    )
    fields.update(overrides)
    return sc.TrialTrace(**fields)


def _tip_trace(dxyz, *, entrance_dz: float = SFP, plug: str = "sfp", d0: float = 0.2) -> sc.TrialTrace:
    """No insertion event; tip at PORT + dxyz at task end."""
    return make_trace(
        plug_type=plug,
        insertion="none",
        d0_m=d0,
        world_p_tip_end=PORT + np.asarray(dxyz, dtype=float),
        world_p_entrance_end=PORT + np.array([0.0, 0.0, entrance_dz]),
    )


def _force_trace(t: np.ndarray, above_idx) -> np.ndarray:
    f = np.zeros((t.size, 3))
    f[list(above_idx), 2] = 25.0  # 25 N > 20 N threshold
    return f


# ------------------------------------------------------------------ plug type
def test_entrance_depth_is_the_boards():
    """One definition: the scorer's entrance depths are the CAD's and the workcell's (board.depths)."""
    from insertkit.board import cad, depths

    assert cad.ENTRANCE_DEPTH is depths.ENTRANCE_DEPTH
    for plug, depth in depths.ENTRANCE_DEPTH.items():
        assert sc.entrance_depth_m(plug) == depth


def test_entrance_depth_per_plug():
    assert sc.entrance_depth_m("sfp") == 0.0458
    assert sc.entrance_depth_m("sc") == 0.01564
    assert sc.entrance_depth_m("SFP") == 0.0458


def test_unknown_plug_type_names_value_and_allowed():
    with pytest.raises(ValueError, match=r"plug_type.*\['sc', 'sfp'\].*'lc'"):
        sc.entrance_depth_m("lc")
    with pytest.raises(ValueError, match="plug_type"):
        make_trace(plug_type="usb")


# ------------------------------------------------------------------ tier 3: full / wrong port
def test_full_insertion_correct_port_is_75():
    r = sc.tier3_score(make_trace())
    assert (r.score, r.kind) == (75.0, "full")


def test_wrong_port_is_minus_12_cancels_bonuses_keeps_penalties():
    t_force = np.arange(40) * 0.1
    trace = make_trace(
        insertion=sc.InsertionOutcome.WRONG,
        t_force=t_force,
        force=_force_trace(t_force, list(range(1, 7)) + list(range(20, 25))),  # 0.6 + 0.5 = 1.1 s
        off_limit_contact=True,
    )
    b = sc.score_trial(trace)
    assert (b.tier3, b.tier3_kind) == (-12.0, "wrong_port")
    assert (b.duration, b.smoothness, b.efficiency) == (0.0, 0.0, 0.0)
    assert (b.force_penalty, b.contact_penalty) == (-12.0, -24.0)
    assert b.tier2 == -36.0
    assert b.total == pytest.approx(1.0 - 36.0 - 12.0)  # -47


def test_no_task_end_zeroes_tier3_even_with_insertion_event():
    # Section 0: without success=True no task end is recorded, Tier 3 scores 0.
    r = sc.tier3_score(make_trace(success_returned=False))
    assert (r.score, r.kind) == (0.0, "no_task_end")


# ------------------------------------------------------------------ tier 3: partial insertion
@pytest.mark.parametrize(
    ("dz", "expected"),
    [
        (0.0, 50.0),  # at the port bottom: 38 + 12 * (1 - 0/0.0458)
        (-0.009, 50.0),  # 9 mm past the bottom: depth_remaining clipped to 0
        (0.0229, 44.0),  # half way: 38 + 12 * 0.5
        (0.03435, 41.0),  # 3/4 of the depth still to go: 38 + 12 * 0.25
        (0.0458 - 1e-6, 38.000262009),  # just inside the entrance: 38 + 12 * 1e-6 / 0.0458
    ],
)
def test_partial_insertion_depths_sfp(dz, expected):
    r = sc.tier3_score(_tip_trace([0.001, -0.002, dz]))
    assert r.kind == "partial"
    assert r.score == pytest.approx(expected, abs=1e-6)
    assert r.depth_remaining_m == pytest.approx(min(max(dz, 0.0), SFP), abs=1e-12)


def test_partial_insertion_clips_to_38_when_entrance_frame_is_higher():
    # Entrance frame 50 mm up, tip 48 mm up: remaining 48 mm clipped to 45.8 mm -> exactly 38.
    r = sc.tier3_score(_tip_trace([0.0, 0.0, 0.048], entrance_dz=0.050))
    assert (r.kind, r.score) == ("partial", 38.0)


def test_partial_insertion_sc_quarter_depth():
    # SC: 0.25 * 15.64 mm still to go -> 38 + 12 * 0.75 = 47.
    r = sc.tier3_score(_tip_trace([0.0, 0.0, 0.25 * SC_DEPTH], entrance_dz=SC_DEPTH, plug="sc"))
    assert r.kind == "partial"
    assert r.score == pytest.approx(47.0, abs=1e-9)


def test_partial_box_xy_edges():
    inside = sc.tier3_score(_tip_trace([0.0049, 0.0, 0.02]))
    assert inside.kind == "partial"
    assert inside.score == pytest.approx(44.759825, abs=1e-6)  # 38 + 12 * (1 - 0.02/0.0458)
    for dxy in ([0.0051, 0.0, 0.02], [0.0, -0.0051, 0.02]):
        out = sc.tier3_score(_tip_trace(dxy))
        # Outside the 5 mm box: proximity, d = sqrt(0.0051^2 + 0.02^2) = 0.02064 m <= 0.0458 -> 25.
        assert (out.kind, out.score) == ("proximity", 25.0)
        assert out.distance_m == pytest.approx(0.02064001, abs=1e-8)


def test_partial_box_lower_edge_port_z_minus_10mm():
    assert sc.tier3_score(_tip_trace([0.0, 0.0, -0.0099])).score == 50.0
    below = sc.tier3_score(_tip_trace([0.0, 0.0, -0.0101]))
    assert (below.kind, below.score) == ("proximity", 25.0)  # d = 10.1 mm <= 45.8 mm


def test_partial_insertion_function_returns_none_outside():
    assert sc.partial_insertion([0, 0, 0.05], PORT, [0, 0, SFP], SFP) is None  # above the entrance
    r = sc.partial_insertion([0, 0, 0.0229], PORT, [0, 0, SFP], SFP)
    assert r is not None and r.score == pytest.approx(44.0)


# ------------------------------------------------------------------ tier 3: proximity
def test_proximity_full_inside_entrance_depth():
    assert sc.proximity_score(0.04, 0.2, SFP) == 25.0
    assert sc.proximity_score(SFP, 0.2, SFP) == 25.0


def test_proximity_linear_part_by_hand():
    # Tip 30 mm above the entrance, on axis: d = 0.0758; r = 0.5 * 0.2 = 0.1;
    # 25 * (0.0458 + 0.1 - 0.0758) / 0.1 = 25 * 0.7 = 17.5.
    r = sc.tier3_score(_tip_trace([0.0, 0.0, SFP + 0.03]))
    assert r.kind == "proximity"
    assert r.distance_m == pytest.approx(0.0758)
    assert r.score == pytest.approx(17.5, abs=1e-9)
    assert sc.proximity_score(0.0958, 0.2, SFP) == pytest.approx(12.5)  # half way down the ramp


def test_proximity_beyond_radius_is_zero():
    assert sc.tier3_score(_tip_trace([0.0, 0.0, SFP + 0.11])).score == 0.0  # d = 0.1558 > 0.1458
    assert sc.proximity_score(SFP + 0.1, 0.2, SFP) == pytest.approx(0.0, abs=1e-9)
    # d0 = 0 gives a zero-width ramp: 25 inside, 0 from the entrance depth on (upstream clamp order).
    assert sc.proximity_score(0.03, 0.0, SFP) == 25.0
    assert sc.proximity_score(0.05, 0.0, SFP) == 0.0


def test_jump_from_25_to_38_at_entrance_plane():
    above = sc.tier3_score(_tip_trace([0.001, 0.001, SFP + 0.0005]))
    below = sc.tier3_score(_tip_trace([0.001, 0.001, SFP - 0.0005]))
    # above: d = sqrt(2e-6 + 0.0463^2) = 0.0463216; 25 * (0.1458 - 0.0463216) / 0.1 = 24.8696
    assert above.kind == "proximity"
    assert above.score == pytest.approx(24.869602, abs=1e-6)
    # below: 38 + 12 * 0.0005 / 0.0458 = 38.131004
    assert below.kind == "partial"
    assert below.score == pytest.approx(38.131004, abs=1e-6)
    assert below.score - above.score > 13.0


# ------------------------------------------------------------------ tier 2: duration
@pytest.mark.parametrize(
    ("seconds", "expected"),
    [(0.0, 12.0), (3.0, 12.0), (5.0, 12.0), (32.5, 6.0), (60.0, 0.0), (90.0, 0.0)],
)
def test_duration_score(seconds, expected):
    assert sc.duration_score(seconds) == pytest.approx(expected)


# ------------------------------------------------------------------ tier 2: smoothness
def test_constant_velocity_has_zero_jerk_full_smoothness():
    t, v = _const_vel()
    jerk = sc.smoothness_jerk(t, v)
    assert jerk == pytest.approx(0.0, abs=1e-9)
    assert sc.smoothness_score(jerk) == pytest.approx(6.0)
    norms, weights = sc.jerk_windows(t, v)
    assert norms.size == 500 - 14  # every 15-sample window counts (|v| = 0.054 m/s)
    assert weights == pytest.approx(np.full(486, 14 * 0.002))  # window duration, first to last stamp


def test_quadratic_velocity_jerk_is_2c2():
    # v_x = 12.5 t^2 -> jerk = 2 * 12.5 = 25 m/s^3 in every window -> 6 * (1 - 25/50) = 3.
    t = 0.1 + np.arange(500) * 0.002
    v = np.zeros((500, 3))
    v[:, 0] = 12.5 * t**2
    jerk = sc.smoothness_jerk(t, v)
    assert jerk == pytest.approx(25.0, rel=1e-9)
    assert sc.smoothness_score(jerk) == pytest.approx(3.0)


def test_quadratic_velocity_non_uniform_stamps():
    rng = np.random.default_rng(0)
    t = 0.1 + np.cumsum(rng.uniform(0.001, 0.003, 400))
    v = np.zeros((400, 3))
    v[:, 1] = -12.5 * t**2  # exact quadratic: every window fits it exactly, |jerk| = 25
    assert sc.smoothness_jerk(t, v) == pytest.approx(25.0, rel=1e-7)


def test_slow_windows_are_excluded():
    # Samples 0..99 zig-zag at |v| = 1 mm/s (huge fitted jerk, but below 0.01 m/s), then from sample 100
    # v_x = 12.5 (t - t100)^2. A window counts when its centre speed > 0.01 m/s, i.e. centre >= 115
    # (12.5 * (14 * 0.002)^2 = 0.0098, 12.5 * (15 * 0.002)^2 = 0.01125), so every counted window lies in the
    # quadratic part (first sample >= 108) and J = 25 exactly.
    n, dt = 300, 0.002
    t = np.arange(n) * dt
    v = np.zeros((n, 3))
    v[:100, 0] = 0.001 * (-1.0) ** np.arange(100)
    v[100:, 0] = 12.5 * (t[100:] - t[100]) ** 2
    norms, _ = sc.jerk_windows(t, v)
    assert norms.size == (n - 8) - 115 + 1  # centres 115 .. n-8
    assert sc.smoothness_jerk(t, v) == pytest.approx(25.0, rel=1e-9)


def test_time_weighting_matches_reference_loop():
    # Independent per-window np.polyfit reference, weighted by window duration.
    rng = np.random.default_rng(1)
    t = np.cumsum(rng.uniform(0.001, 0.004, 200))
    v = np.column_stack([0.1 + 0.3 * np.sin(7 * t), 0.05 * np.cos(11 * t), rng.normal(0, 0.002, 200)])
    num = den = 0.0
    for i in range(7, 200 - 7):
        if np.linalg.norm(v[i]) <= 0.01:
            continue
        tw, vw = t[i - 7 : i + 8] - t[i], v[i - 7 : i + 8]
        jerk = np.array([2.0 * np.polyfit(tw, vw[:, a], 2)[0] for a in range(3)])
        num += np.linalg.norm(jerk) * (tw[-1] - tw[0])
        den += tw[-1] - tw[0]
    assert sc.smoothness_jerk(t, v) == pytest.approx(num / den, rel=1e-8)


def test_no_counted_window_scores_zero_like_upstream():
    t, v = _const_vel(v=(0.005, 0.0, 0.0))  # 5 mm/s: below the 0.01 m/s gate everywhere
    assert sc.jerk_windows(t, v)[0].size == 0
    assert sc.smoothness_jerk(t, v) == 0.0
    assert sc.jerk_windows(t[:14], v[:14])[0].size == 0  # fewer than 15 samples: no window at all
    b = sc.score_trial(make_trace(t_vel=t, tcp_vel=v))
    assert (b.jerk_windows_counted, b.smoothness) == (0, sc.SMOOTHNESS_NO_WINDOW_SCORE)
    assert sc.SMOOTHNESS_NO_WINDOW_SCORE == 0.0


@pytest.mark.parametrize(("jerk", "expected"), [(0.0, 6.0), (12.5, 4.5), (50.0, 0.0), (80.0, 0.0)])
def test_smoothness_score(jerk, expected):
    assert sc.smoothness_score(jerk) == pytest.approx(expected)


# ------------------------------------------------------------------ tier 2: efficiency
def test_path_length_polyline():
    assert sc.path_length([[0, 0, 0], [0.3, 0.4, 0], [0.3, 0.4, 1.2]]) == pytest.approx(1.7)
    assert sc.path_length(np.zeros((1, 3))) == 0.0


@pytest.mark.parametrize(("extra", "expected"), [(0.0, 6.0), (0.5, 3.0), (2.0, 0.0), (-0.1, 6.0)])
def test_efficiency_score(extra, expected):
    assert sc.efficiency_score(0.2 + extra, 0.2) == pytest.approx(expected)


# ------------------------------------------------------------------ tier 2: force / contact penalties
def test_force_0p9_s_above_no_penalty():
    t = np.arange(30) * 0.1
    f = _force_trace(t, range(1, 10))  # samples 1..9, each adds 0.1 s since the previous sample
    assert sc.force_time_above(t, f) == pytest.approx(0.9)
    assert sc.force_penalty(sc.force_time_above(t, f)) == 0.0


def test_force_1p1_s_in_two_bursts_penalised():
    t = np.arange(40) * 0.1
    f = _force_trace(t, list(range(1, 7)) + list(range(20, 25)))  # 0.6 s + 0.5 s
    assert sc.force_time_above(t, f) == pytest.approx(1.1)
    assert sc.force_penalty(sc.force_time_above(t, f)) == -12.0


def test_force_exactly_1s_not_penalised_and_norm_is_used():
    t = np.arange(20) * 0.125  # exact binary steps: 8 samples -> exactly 1.0 s
    f = np.zeros((20, 3))
    f[1:9] = [15.0, 15.0, 0.0]  # each axis < 20 N but |F| = 21.2 N > 20 N
    f[12] = [12.0, 16.0, 0.0]  # |F| = 20 N exactly: not above
    assert sc.force_time_above(t, f) == 1.0
    assert sc.force_penalty(1.0) == 0.0


def test_contact_penalty():
    assert sc.contact_penalty(True) == -24.0
    assert sc.contact_penalty(False) == 0.0


# ------------------------------------------------------------------ bonus gating and totals
def test_bonuses_withheld_without_success_but_penalties_apply():
    b = sc.score_trial(make_trace(success_returned=False, off_limit_contact=True))
    assert (b.tier3, b.duration, b.smoothness, b.efficiency) == (0.0, 0.0, 0.0, 0.0)
    assert not b.bonuses_awarded
    assert b.contact_penalty == -24.0
    assert b.total == pytest.approx(1.0 - 24.0)


def test_bonuses_withheld_when_tier3_is_zero_but_penalties_apply():
    t_force = np.arange(40) * 0.1
    trace = dataclasses.replace(
        _tip_trace([0.0, 0.0, 0.5]),  # 0.5 m from the port: proximity 0
        t_force=t_force,
        force=_force_trace(t_force, range(1, 13)),  # 1.2 s above 20 N
    )
    b = sc.score_trial(trace)
    assert (b.tier3, b.tier3_kind) == (0.0, "proximity")
    assert (b.duration, b.smoothness, b.efficiency) == (0.0, 0.0, 0.0)
    assert b.force_penalty == -12.0
    assert b.total == pytest.approx(1.0 - 12.0)


def test_perfect_trial_totals_100_and_serialises():
    b = sc.score_trial(make_trace())
    assert (b.tier1, b.duration, b.smoothness, b.efficiency, b.tier3) == (1.0, 12.0, 6.0, 6.0, 75.0)
    assert (b.force_penalty, b.contact_penalty) == (0.0, 0.0)
    assert b.tier2 == 24.0
    assert b.total == 100.0
    assert b.path_length_m == pytest.approx(0.15)
    d = json.loads(json.dumps(b.to_dict()))
    assert d["total"] == 100.0 and d["tier3_kind"] == "full"


def test_partial_trial_total_by_hand():
    # Half-way partial (44) in 32.5 s (6), J = 0 (6), L = 0.15 <= d0 (6): 1 + 18 + 44 = 63.
    trace = dataclasses.replace(_tip_trace([0.0, 0.0, 0.0229]), duration_s=32.5)
    assert sc.score_trial(trace).total == pytest.approx(63.0, abs=1e-9)


def test_policy_not_ok_loses_tier1():
    assert sc.score_trial(make_trace(policy_ok=False)).tier1 == 0.0


# ------------------------------------------------------------------ bad input
@pytest.mark.parametrize(
    ("overrides", "field"),
    [
        (dict(tcp_vel=np.full((500, 3), np.nan)), "tcp_vel"),
        (dict(t_force=np.arange(99) * 0.01), "force"),
        (dict(tcp_vel=np.zeros((499, 3))), "tcp_vel"),
        (dict(t_vel=np.zeros(500)), "t_vel"),
        (dict(world_p_tip_end=np.zeros(2)), "world_p_tip_end"),
        (dict(world_p_port_end=[0.0, np.inf, 0.0]), "world_p_port_end"),
        (dict(tcp_pos=np.zeros((5, 2))), "tcp_pos"),
        (dict(duration_s=-1.0), "duration_s"),
        (dict(d0_m=float("nan")), "d0_m"),
        (dict(insertion="maybe"), "insertion"),
    ],
)
def test_bad_trace_input_names_field(overrides, field):
    with pytest.raises(ValueError, match=field):
        make_trace(**overrides)


def test_trace_arrays_are_read_only_copies():
    pos = np.zeros((3, 3))
    trace = make_trace(tcp_pos=pos)
    pos[1] = 1.0  # the caller's array is copied
    assert sc.path_length(trace.tcp_pos) == 0.0
    with pytest.raises(ValueError):
        trace.tcp_pos[0, 0] = 1.0


def test_insertion_outcome_compares_the_fired_port_with_the_target():
    assert sc.insertion_outcome(None, ("m", "p")) is sc.InsertionOutcome.NONE
    assert sc.insertion_outcome(("m", "p"), ("m", "p")) is sc.InsertionOutcome.CORRECT
    assert sc.insertion_outcome(("m", "q"), ("m", "p")) is sc.InsertionOutcome.WRONG
    assert sc.insertion_outcome("m/p", "m/p") is sc.InsertionOutcome.CORRECT  # a record's names


def test_scoring_imports_without_the_simulator():
    """The rules are pure: a fresh interpreter scores a trace without loading MuJoCo, `insertkit.sim` or
    trimesh (the AIC bridge and offline re-scoring use them where no simulator is installed), and of
    insertkit only what design.md lets scoring import (board, the root package)."""
    code = (
        "import sys, numpy as np\n"
        "from insertkit.scoring import TrialTrace, score_trial\n"
        "z = np.zeros((0, 3))\n"
        "t = TrialTrace('sfp', True, True, 3.0, 0.2, [0, 0, 0], [0, 0, 0], [0, 0, 0.0458], 'correct',\n"
        "               np.zeros(0), z, z, np.zeros(0), z)\n"
        "assert score_trial(t).tier3 == 75.0\n"
        "print(sorted(m for m in sys.modules if m in ('mujoco', 'trimesh') or m.startswith('insertkit.sim')))\n"
        "print(' '.join(sorted({m.split('.')[1] for m in sys.modules if m.startswith('insertkit.')})))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    forbidden, layers = out.stdout.strip().splitlines()
    assert forbidden == "[]"
    assert set(layers.split()) <= {"scoring", "board"}, layers
