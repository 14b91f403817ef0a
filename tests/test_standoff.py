"""The standoff planner and the action law as pure functions: axis alignment, standoff, a path clear of
the board and close to the straight distance, minimum-jerk ends, the descent profile, action clipping."""

import itertools

import numpy as np
import pytest

from insertkit.board.grasp import noisy_tcp_T_tip, nominal_tcp_T_tip
from insertkit.geometry_ctrl.actions import (
    DEFAULT_ACTION_SCALE,
    action_from_targets,
    apply_delta,
    clip_gains,
    delta_action,
)
from insertkit.geometry_ctrl.impedance import ImpedanceGains
from insertkit.geometry_ctrl.standoff import (
    ApproachConfig,
    DescentProfile,
    axis_offset,
    descent_standoffs,
    insertion_axis_in_tcp,
    min_jerk,
    min_jerk_peak_jerk,
    plan_approach,
    standoff_tcp_target,
    world_T_tip_on_axis,
)
from insertkit.transforms import inv, make_T, rot_x, so3_exp, so3_log

E = {"sfp": 0.0458, "sc": 0.01564}


def _random_port(rng):
    """A port whose z axis points (nearly) down, as on the board, at a random board pose."""
    R = rot_x(np.pi) @ so3_exp(rng.normal(0, 0.02, 3))
    R = so3_exp([0, 0, rng.uniform(-np.pi, np.pi)]) @ R
    return make_T(R, rng.uniform([-0.1, -0.2, 1.15], [0.3, 0.2, 1.30]))


def _random_grasp(rng, plug):
    return noisy_tcp_T_tip(nominal_tcp_T_tip(plug), rng)


@pytest.mark.parametrize("standoff", [0.04, 0.01, 0.0, -0.01])
@pytest.mark.parametrize("plug", ["sfp", "sc"])
def test_standoff_target_puts_the_tip_on_the_axis_aligned(standoff, plug):
    rng = np.random.default_rng(7)
    for _ in range(20):
        port, grasp = _random_port(rng), _random_grasp(rng, plug)
        tcp = standoff_tcp_target(port, grasp, E[plug], standoff)
        off = axis_offset(tcp @ grasp, port, E[plug])
        assert off.standoff == pytest.approx(standoff, abs=1e-12)
        assert off.lateral_norm < 1e-12
        assert off.axis_angle < 1e-7 and abs(off.twist) < 1e-7
        # The plug axis, seen from the TCP, is the port axis in the world.
        axis_world = tcp[:3, :3] @ insertion_axis_in_tcp(grasp)
        assert np.allclose(axis_world, port[:3, 2], atol=1e-12)


def test_lateral_offset_and_tip_on_axis():
    rng = np.random.default_rng(1)
    port = _random_port(rng)
    T = world_T_tip_on_axis(port, E["sfp"], 0.02, lateral=(0.001, -0.0005))
    off = axis_offset(T, port, E["sfp"])
    assert off.standoff == pytest.approx(0.02)
    assert np.allclose(off.lateral, [0.001, -0.0005])
    # The mouth is E before the port frame: standoff 0 is the mouth, -E the seat.
    assert np.allclose(world_T_tip_on_axis(port, E["sfp"], -E["sfp"]), port)


@pytest.mark.parametrize("plug, standoff", [("sfp", 0.04), ("sfp", 0.01), ("sc", 0.0), ("sc", 0.04)])
def test_approach_clears_the_board_and_ends_on_the_axis(plug, standoff):
    rng = np.random.default_rng(3)
    cfg = ApproachConfig()
    for _ in range(10):
        port, grasp = _random_port(rng), _random_grasp(rng, plug)
        mouth_z = (port @ np.array([0, 0, -E[plug], 1.0]))[2]
        top = mouth_z + rng.uniform(-0.02, 0.15)  # tallest part: anywhere from below the mouth to 15 cm up
        start = standoff_tcp_target(port, grasp, E[plug], 0.0)
        start[:3, 3] += rng.uniform([-0.15, -0.15, 0.0], [0.15, 0.15, 0.05]) + np.array(
            [0, 0, top - mouth_z + 0.1]
        )
        start[:3, :3] = so3_exp(rng.normal(0, 0.3, 3)) @ start[:3, :3]
        plan = plan_approach(start, port, grasp, E[plug], standoff, top, cfg)
        poses = [T for _, T in plan.targets(0.05)]
        assert np.allclose(poses[-1], plan.world_T_tcp_handoff)
        end = axis_offset(plan.world_T_tcp_handoff @ grasp, port, E[plug])
        assert end.standoff == pytest.approx(standoff) and end.lateral_norm < 1e-12
        for name, T in plan.targets(0.01):
            tip = (T @ grasp)[:3, 3]
            off = axis_offset(T @ grasp, port, E[plug])
            if name == "approach":  # sideways: the tip stays above the tallest part
                assert tip[2] >= top + cfg.clearance - 1e-9
            else:  # down the axis: on it, aligned, above the handoff
                assert off.lateral_norm < 1e-9 and off.axis_angle < 1e-6
                assert off.standoff >= standoff - 1e-9
        # Path length: the straight legs; never more than the direct distance plus the drop on the axis.
        direct = np.linalg.norm(plan.world_T_tcp_handoff[:3, 3] - start[:3, 3])
        sampled = sum(np.linalg.norm(b[:3, 3] - a[:3, 3]) for a, b in itertools.pairwise(poses))
        assert sampled == pytest.approx(plan.path_length, rel=1e-6, abs=1e-3)
        assert direct - 1e-9 <= plan.path_length <= direct + 2 * (plan.travel_height - standoff) + 1e-9


def test_one_leg_when_the_handoff_is_above_the_travel_height():
    port = make_T(rot_x(np.pi), (0.2, 0.0, 1.2))
    grasp = nominal_tcp_T_tip("sfp")
    start = standoff_tcp_target(port, grasp, E["sfp"], 0.2)
    plan = plan_approach(start, port, grasp, E["sfp"], 0.06, obstacle_top_z=1.2 - E["sfp"])
    assert [s.name for s in plan.segments] == ["approach"]


def test_min_jerk_profile_and_peak_jerk():
    s = np.linspace(0, 1, 10001)
    x = np.array([min_jerk(v) for v in s])
    h = s[1] - s[0]
    v, a = np.gradient(x, h), np.gradient(np.gradient(x, h), h)
    assert x[0] == 0 and x[-1] == 1
    assert abs(v[0]) < 1e-3 and abs(v[-1]) < 1e-3 and abs(a[1]) < 1e-2 and abs(a[-2]) < 1e-2
    j = np.gradient(a, h)
    assert np.max(np.abs(j[5:-5])) == pytest.approx(60.0, rel=1e-2)  # D = T = 1
    assert min_jerk_peak_jerk(0.15, 1.5) == pytest.approx(60 * 0.15 / 1.5**3)


def test_descent_profile_is_monotone_slow_near_the_mouth_and_seat():
    p = DescentProfile()
    dt = 0.05
    s = descent_standoffs(0.04, -E["sfp"] - 0.003, E["sfp"], dt, p)
    assert s[-1] == -E["sfp"] - 0.003
    steps = -np.diff([0.04, *s]) / dt
    assert np.all(steps > 0)
    arr = np.array(s)
    assert np.all(steps[arr > p.slow_zone + p.free_speed * dt] == pytest.approx(p.free_speed))
    assert np.all(
        steps[(arr < p.slow_zone - 1e-9) & (arr > -E["sfp"] + p.bottom_zone)] <= p.insert_speed + 1e-12
    )


def test_delta_action_round_trip_and_clipping():
    rng = np.random.default_rng(0)
    cmd = make_T(so3_exp(rng.normal(0, 1, 3)), rng.normal(0, 1, 3))
    small = cmd @ make_T(so3_exp([0.001, -0.002, 0.003]), [0.0005, -0.001, 0.0015])
    a, new = delta_action(cmd, small, DEFAULT_ACTION_SCALE)
    assert np.all(np.abs(a) <= 1) and np.allclose(new, small, atol=1e-12)
    assert np.allclose(apply_delta(cmd, a, DEFAULT_ACTION_SCALE), small, atol=1e-12)
    far = cmd @ make_T(so3_exp([0.5, 0, 0]), [0.05, 0, 0])
    a, new = delta_action(cmd, far, DEFAULT_ACTION_SCALE)
    assert a[0] == 1.0 and a[3] == 1.0
    d = inv(cmd) @ new
    assert d[0, 3] == pytest.approx(DEFAULT_ACTION_SCALE[0])
    assert np.linalg.norm(so3_log(d[:3, :3])) == pytest.approx(DEFAULT_ACTION_SCALE[1])
    norm, raw = action_from_targets(cmd, far, DEFAULT_ACTION_SCALE)
    assert norm[0] == pytest.approx(25.0) and raw[0] == pytest.approx(0.05)  # demos keep the real step


def test_clip_gains_caps_the_wrench_at_the_challenge_limit():
    greedy = ImpedanceGains.uniform(1e5, 1e4, 1e4, 1e3, max_wrench=(50.0,) * 6)
    g = clip_gains(greedy)
    assert g.max_wrench == (10.0,) * 6
    assert max(g.stiffness[:3]) <= 3000 and max(g.stiffness[3:]) <= 200
    modest = ImpedanceGains.uniform(800.0, 12.0, 110.0, 1.0)
    assert clip_gains(modest) == modest
