"""Simulation speed of the workcell, each number next to a peer measured in the same run.

    python benchmarks/sim_speed.py [--seconds 5] [--cycles 2000] [--repeats 7] [--json PATH] [--profile]

On the sample config's trial_1 (seed 0) it measures:
1. real-time factor (simulated s per wall s) of the 500 Hz controlled loop, no rendering: holding still
   and during a PrivilegedTeacher episode; peer: bare `mj_step` of the same model and state.
2. one controlled step (`Workcell._control_cycle`: controller + 2 x mj_step + bookkeeping) against the
   bare peer (2 x `mj_step` on a copy of the same state, timed interleaved cycle by cycle), free and in
   contact, and the controlled step broken into controller / physics / recording.
3. ms per three-view wrist render (left, center, right) at 128 px and at full resolution, with and
   without the arm meshes, depth at 128 px; peers: a bare `mujoco.Renderer` of the same scene, and the
   controlled loop (a render's cost in control cycles, and the RTF with 3 views at 20 Hz).
Absolute times on a shared machine are noise; the ratios are the result. `--profile` adds a cProfile of
`--cycles` controlled steps, free and in contact (top functions by own time).

One script (about 450 lines): the simulation's speed against its peers, measured in one run.
"""

from __future__ import annotations

import argparse
import cProfile
import io
import json
import os
import platform
import pstats
import statistics
import sys
import time
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")  # this script imports mujoco itself, before insertkit.sim

import mujoco
import numpy as np

from insertkit.api import CAMERAS
from insertkit.board.config import load_trials
from insertkit.geometry_ctrl.teacher import PrivilegedTeacher
from insertkit.sim.workcell import (
    CONTROL_DT,
    FT_PERIOD_CYCLES,
    OFFLIMIT_PERIOD_S,
    SimulationUnstableError,
    Workcell,
)
from insertkit.sim.world import WorldOptions

SAMPLE_CONFIG = Path(__file__).resolve().parents[1] / "datasets" / "aic_sample_config.yaml"
TRIAL, SEED = "trial_1", 0
GOAL_RTF, GOAL_STEP_RATIO = 10.0, 3.0
OBS_DT = 0.05  # policies observe at 20 Hz


def load_trial():
    return load_trials(SAMPLE_CONFIG).trial(TRIAL)


# --- 1 + 2: control loop against bare mj_step -----------------------------------------------------
def paired_step_times(cell: Workcell, cycles: int) -> dict:
    """Interleaved, cycle by cycle: copy the cell's state into a peer MjData (not timed), time 2 x
    mj_step on the peer, then time the cell's own `_control_cycle` from that same state."""
    m, d = cell.model, cell.data
    peer = mujoco.MjData(m)
    n_sub = cell._n_sub
    step = mujoco.mj_step
    pc = time.perf_counter
    ctrl, bare = np.empty(cycles), np.empty(cycles)
    ncon = np.empty(cycles)
    for i in range(cycles):
        mujoco.mj_copyData(peer, m, d)
        t0 = pc()
        for _ in range(n_sub):
            step(m, peer)
        t1 = pc()
        cell._control_cycle()
        t2 = pc()
        bare[i], ctrl[i], ncon[i] = t1 - t0, t2 - t1, d.ncon
    return {
        "cycles": cycles,
        "ncon_mean": float(ncon.mean()),
        "controlled_us_mean": 1e6 * float(ctrl.mean()),
        "controlled_us_median": 1e6 * float(np.median(ctrl)),
        "bare_us_mean": 1e6 * float(bare.mean()),
        "bare_us_median": 1e6 * float(np.median(bare)),
        "ratio_mean": float(ctrl.sum() / bare.sum()),
        "ratio_median": float(np.median(ctrl) / np.median(bare)),
        "bare_rtf": CONTROL_DT / float(bare.mean()),
        "controlled_rtf": CONTROL_DT / float(ctrl.mean()),
    }


def breakdown(cell: Workcell, cycles: int) -> dict:
    """Per-part cost of the controlled step. The loop body mirrors `Workcell._control_cycle` with a
    clock between the parts; `pinocchio` is an extra (side-effect free) FK + Jacobian + gravity call
    on the same q, i.e. the share of `controller.torque` spent in pinocchio."""
    m, d = cell.model, cell.data
    pc = time.perf_counter
    keys = (
        "interp",
        "pinocchio",
        "torque",
        "physics",
        "warning",
        "touch",
        "offlimit",
        "ft",
        "twist",
        "append",
    )
    acc = dict.fromkeys(keys, 0.0)
    t_start = pc()
    for _ in range(cycles):
        t0 = pc()
        q, dq = d.qpos[:6].copy(), d.qvel[:6].copy()
        target = cell.interp.next()
        t1 = pc()
        cell.kin.fk_and_jacobian(q)
        cell.kin.gravity(q)
        t2 = pc()
        tau = cell.controller.torque(q, dq, target, cell.gains)
        d.ctrl[:6] = tau
        t3 = pc()
        for _ in range(cell._n_sub):
            mujoco.mj_step(m, d)
        t4 = pc()
        if np.count_nonzero(d.warning.number):
            raise SimulationUnstableError(f"MuJoCo warning at t={d.time:.3f} s")
        t = cell.time
        t5 = pc()
        cell._check_touch(t)
        t6 = pc()
        if t >= cell._next_offlimit_check:
            cell._check_offlimit(t)
            cell._next_offlimit_check += OFFLIMIT_PERIOD_S
        t7 = pc()
        tr = cell.trace
        sample_ft = (len(tr.t) + 1) % FT_PERIOD_CYCLES == 0  # the 100 Hz sensor, as in _control_cycle
        w = cell.ft_tared() if sample_ft else None
        t8 = pc()
        v = cell.tcp_twist_world()[:3]
        t9 = pc()
        tr.t.append(t)
        tr.tcp_pos.append(d.site_xpos[cell.tcp_site].copy())
        tr.tcp_vel.append(v)
        if w is not None:
            tr.t_force.append(t)
            tr.force.append(w[:3])
            tr.torque.append(w[3:])
        t10 = pc()
        for k, a, b in zip(
            keys,
            (t0, t1, t2, t3, t4, t5, t6, t7, t8, t9),
            (t1, t2, t3, t4, t5, t6, t7, t8, t9, t10),
            strict=True,
        ):
            acc[k] += b - a
    total = pc() - t_start
    us = {k: 1e6 * v / cycles for k, v in acc.items()}
    controller = us["interp"] + us["torque"]
    recording = us["warning"] + us["touch"] + us["offlimit"] + us["ft"] + us["twist"] + us["append"]
    return {
        "cycles": cycles,
        "parts_us": us,
        "controller_us": controller,  # interp.next + controller.torque (pinocchio inside)
        "pinocchio_us": us["pinocchio"],  # the extra call (not part of the cycle)
        "physics_us": us["physics"],
        "recording_us": recording,
        "instrumented_total_us": 1e6 * total / cycles - us["pinocchio"],
    }


def hold_rtf(cell: Workcell, seconds: float) -> dict:
    t_sim0 = cell.data.time
    t0 = time.perf_counter()
    cell.run(seconds)
    wall = time.perf_counter() - t0
    sim = cell.data.time - t_sim0
    return {"sim_s": sim, "wall_s": wall, "rtf": sim / wall}


def teacher_rtf(trial) -> tuple[dict, Workcell]:
    cell = Workcell(trial, seed=SEED)
    t0 = time.perf_counter()
    ok = PrivilegedTeacher().insert(cell)
    wall = time.perf_counter() - t0
    ev = cell.event
    return {
        "sim_s": cell.time,
        "wall_s": wall,
        "rtf": cell.time / wall,
        "returned": bool(ok),
        "event": None if ev is None else f"{ev.module}/{ev.port}",
        "event_time_s": None if ev is None else ev.time_s,
    }, cell


# --- 3: rendering ---------------------------------------------------------------------------------
def _median_ms(fn, repeats: int, warmup: int = 2) -> float:
    for _ in range(warmup):
        fn()
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return 1e3 * statistics.median(times)


def _gl_renderer() -> str:
    """GL_RENDERER of the current context (Mesa llvmpipe = software rendering), if PyOpenGL is there."""
    try:
        from OpenGL import GL

        return GL.glGetString(GL.GL_RENDERER).decode()
    except Exception:  # pragma: no cover - PyOpenGL missing or no current context
        return "?"


def profile_cycles(cell: Workcell, cycles: int, top: int = 15) -> str:
    pr = cProfile.Profile()
    pr.enable()
    for _ in range(cycles):
        cell._control_cycle()
    pr.disable()
    buf = io.StringIO()
    pstats.Stats(pr, stream=buf).sort_stats("tottime").print_stats(top)
    lines = [
        ln
        for ln in buf.getvalue().splitlines()
        if ln.strip() and "Ordered by" not in ln and "List reduced" not in ln
    ]
    return "\n".join(
        ln.replace(str(Path(np.__file__).parents[1]) + os.sep, "").replace(
            str(Path(__file__).resolve().parents[1]) + os.sep, ""
        )
        for ln in lines
    )


def render_times(trial, arm_meshes: bool, repeats: int) -> dict:
    t0 = time.perf_counter()
    cell = Workcell(trial, seed=SEED, options=WorldOptions(camera_scale=1.0, arm_meshes=arm_meshes))
    build_s = time.perf_counter() - t0
    full = cell.spec.cameras["center"]
    out = {"build_s": build_s, "full_size": [full.width, full.height]}

    def views(size=None, depth=False):
        return lambda: [cell.render(c, size, size, depth=depth) for c in CAMERAS]

    out["rgb128_ms"] = _median_ms(views(128), repeats)
    out["depth128_ms"] = _median_ms(views(128, depth=True), repeats)
    out["rgbfull_ms"] = _median_ms(views(None), repeats)
    # Peer: a bare mujoco.Renderer of the same model, cameras and geom groups, no wrapper around it.
    r = mujoco.Renderer(cell.model, 128, 128)
    opt = mujoco.MjvOption()
    opt.geomgroup[:] = [1, 1, 0, 0, 0, 0]

    def bare():
        for c in CAMERAS:
            r.update_scene(cell.data, camera=c, scene_option=opt)
            r.render()

    out["bare_rgb128_ms"] = _median_ms(bare, repeats)
    out["gl_renderer"] = _gl_renderer()
    r.close()
    cell.close()
    return out


# --- report ---------------------------------------------------------------------------------------
def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seconds", type=float, default=5.0, help="simulated seconds of the hold-still run")
    ap.add_argument("--cycles", type=int, default=2000, help="control cycles per step-ratio measurement")
    ap.add_argument("--repeats", type=int, default=7, help="timed repeats per render measurement (median)")
    ap.add_argument("--json", type=Path, default=None, help="write the numbers here")
    ap.add_argument(
        "--profile", action="store_true", help="also cProfile --cycles controlled steps, free and in contact"
    )
    args = ap.parse_args(argv)

    trial = load_trial()
    res: dict = {
        "trial": TRIAL,
        "seed": SEED,
        "plug_type": trial.task.plug_type,
        "env": {
            "python": platform.python_version(),
            "mujoco": mujoco.__version__,
            "numpy": np.__version__,
            "MUJOCO_GL": os.environ.get("MUJOCO_GL"),
            "cpus": os.cpu_count(),
            "machine": platform.machine(),
        },
    }
    try:
        import pinocchio

        res["env"]["pinocchio"] = pinocchio.__version__
    except Exception:  # pragma: no cover
        pass

    # 1a + 2 (free): hold still at home.
    cell = Workcell(trial, seed=SEED)
    cell.run(0.2)  # warm-up
    res["hold"] = hold_rtf(cell, args.seconds)
    res["step_free"] = paired_step_times(cell, args.cycles)
    res["breakdown_free"] = breakdown(cell, args.cycles)
    profiles = {"free": profile_cycles(cell, args.cycles)} if args.profile else {}
    cell.close()
    # 1b: a teacher episode on a fresh cell; 2 (contact): keep pressing the seated plug afterwards.
    res["teacher"], cell = teacher_rtf(trial)
    res["step_contact"] = paired_step_times(cell, args.cycles)
    res["breakdown_contact"] = breakdown(cell, args.cycles)
    if args.profile:
        profiles["contact"] = profile_cycles(cell, args.cycles)
    cell.close()
    # 3: rendering.
    res["render"] = {
        "capsules": render_times(trial, False, args.repeats),
        "arm_meshes": render_times(trial, True, args.repeats),
    }
    cycle_us = res["step_free"]["controlled_us_mean"]
    for r in res["render"].values():
        r["rgb128_in_cycles"] = 1e3 * r["rgb128_ms"] / cycle_us
        # RTF when a policy renders the three 128 px views every 50 ms of sim time.
        r["rtf_with_rgb128_at_20hz"] = OBS_DT / (
            OBS_DT / CONTROL_DT * cycle_us * 1e-6 + r["rgb128_ms"] * 1e-3
        )
    res["goals"] = {
        "rtf_min": GOAL_RTF,
        "step_ratio_max": GOAL_STEP_RATIO,
        "rtf_hold_ok": res["hold"]["rtf"] >= GOAL_RTF,
        "rtf_teacher_ok": res["teacher"]["rtf"] >= GOAL_RTF,
        "step_ratio_free_ok": res["step_free"]["ratio_mean"] <= GOAL_STEP_RATIO,
        "step_ratio_contact_ok": res["step_contact"]["ratio_mean"] <= GOAL_STEP_RATIO,
    }
    print_report(res)
    for state, text in profiles.items():
        print(f"\ncProfile, {args.cycles} controlled steps, {state} (top by own time)\n{text}")
    if profiles:
        res["profiles"] = profiles
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(res, indent=2))
        print(f"wrote {args.json}")
    return 0


def _ok(flag: bool) -> str:
    return "ok" if flag else "MISSED"


def print_report(r: dict) -> None:
    e = r["env"]
    print(
        f"sim_speed: {r['trial']} ({r['plug_type']}) seed {r['seed']} | mujoco {e['mujoco']} "
        f"pinocchio {e.get('pinocchio', '?')} numpy {e['numpy']} | MUJOCO_GL={e['MUJOCO_GL']} "
        f"({r['render']['capsules']['gl_renderer']}) | {e['cpus']} cpus"
    )
    print("absolute times are shared-machine noise; compare the ratios\n")
    sf, sc, h, t = r["step_free"], r["step_contact"], r["hold"], r["teacher"]
    print("1. real-time factor, no rendering (sim s / wall s)       ours    bare peer  ours/peer  goal")
    print(
        f"   holding still ({h['sim_s']:.1f} s sim, {h['wall_s']:.2f} s wall)"
        f"{'':<12}{h['rtf']:6.1f}x   {sf['bare_rtf']:6.1f}x    {h['rtf'] / sf['bare_rtf']:5.2f}   >= {GOAL_RTF:.0f}x "
        f"{_ok(r['goals']['rtf_hold_ok'])}"
    )
    print(
        f"   teacher episode ({t['sim_s']:.2f} s sim, {t['wall_s']:.2f} s wall)"
        f"{'':<8}{t['rtf']:6.1f}x   {sc['bare_rtf']:6.1f}x    {t['rtf'] / sc['bare_rtf']:5.2f}   >= {GOAL_RTF:.0f}x "
        f"{_ok(r['goals']['rtf_teacher_ok'])}"
    )
    print(
        f"   (teacher: event {t['event']} at {t['event_time_s']:.3f} s; peer = 2 x mj_step, free / in contact)\n"
        if t["event_time_s"] is not None
        else "   (teacher: no insertion event)\n"
    )
    print("2. controlled step vs 2 x mj_step, same model and state, per 2 ms (interleaved, us)")
    print("   state                  ncon  controlled  bare 2xmj_step  ratio(mean)  ratio(median)  goal")
    for name, s, ok in (
        ("free, holding still", sf, "step_ratio_free_ok"),
        ("in contact, seated", sc, "step_ratio_contact_ok"),
    ):
        print(
            f"   {name:<22}{s['ncon_mean']:5.1f}  {s['controlled_us_mean']:9.1f}  {s['bare_us_mean']:13.1f}  "
            f"{s['ratio_mean']:10.2f}x  {s['ratio_median']:12.2f}x  <= {GOAL_STEP_RATIO:.0f}x {_ok(r['goals'][ok])}"
        )
    print("\n   breakdown of the controlled step (us per cycle, share of the instrumented total)")
    bf, bc = r["breakdown_free"], r["breakdown_contact"]
    rows = [
        ("controller: interp.next (target)", lambda b: b["parts_us"]["interp"]),
        ("controller: controller.torque", lambda b: b["parts_us"]["torque"]),
        ("   of which pinocchio FK+J+g", lambda b: b["pinocchio_us"]),
        ("physics: 2 x mj_step", lambda b: b["physics_us"]),
        ("recording: warning check + time", lambda b: b["parts_us"]["warning"]),
        ("recording: _check_touch", lambda b: b["parts_us"]["touch"]),
        ("recording: _check_offlimit (5 Hz)", lambda b: b["parts_us"]["offlimit"]),
        ("recording: ft_tared (100 Hz, amortized)", lambda b: b["parts_us"]["ft"]),
        ("recording: tcp_twist_world", lambda b: b["parts_us"]["twist"]),
        ("recording: trace appends", lambda b: b["parts_us"]["append"]),
    ]
    print(f"   {'part':<36}{'free':>8}{'':>7}{'contact':>9}")
    for label, f in rows:
        a, c = f(bf), f(bc)
        print(
            f"   {label:<36}{a:8.1f} {100 * a / bf['instrumented_total_us']:4.0f}% "
            f"{c:8.1f} {100 * c / bc['instrumented_total_us']:4.0f}%"
        )
    for label, key in (
        ("= controller", "controller_us"),
        ("= physics", "physics_us"),
        ("= recording", "recording_us"),
    ):
        a, c = bf[key], bc[key]
        print(
            f"   {label:<36}{a:8.1f} {100 * a / bf['instrumented_total_us']:4.0f}% "
            f"{c:8.1f} {100 * c / bc['instrumented_total_us']:4.0f}%"
        )
    print(
        f"   {'instrumented total':<36}{bf['instrumented_total_us']:8.1f}       {bc['instrumented_total_us']:8.1f}"
    )
    print(
        f"   {'(controlled step, timed above)':<36}{sf['controlled_us_mean']:8.1f}       {sc['controlled_us_mean']:8.1f}"
    )
    rc, ra = r["render"]["capsules"], r["render"]["arm_meshes"]
    w, hh = rc["full_size"]
    print(
        "\n3. three-view render (left+center+right), median ms  arm_meshes=False  arm_meshes=True  True/False"
    )
    for label, key in (
        (" RGB 128 x 128", "rgb128_ms"),
        (f" RGB {w} x {hh} (full)", "rgbfull_ms"),
        (" depth 128 x 128", "depth128_ms"),
        (" peer: bare mujoco.Renderer 128 RGB", "bare_rgb128_ms"),
    ):
        print(f"  {label:<49}{rc[key]:10.2f}  {ra[key]:15.2f}  {ra[key] / rc[key]:9.2f}")
    for label, f in (
        (" ratio full / 128 RGB", lambda x: x["rgbfull_ms"] / x["rgb128_ms"]),
        (" ratio depth / RGB at 128", lambda x: x["depth128_ms"] / x["rgb128_ms"]),
        (" ratio cell.render / bare Renderer (128)", lambda x: x["rgb128_ms"] / x["bare_rgb128_ms"]),
        (" 3 x 128 RGB in controlled cycles (free)", lambda x: x["rgb128_in_cycles"]),
        (" RTF with 3 x 128 RGB every 50 ms sim", lambda x: x["rtf_with_rgb128_at_20hz"]),
        (" cell build (s)", lambda x: x["build_s"]),
    ):
        print(f"  {label:<49}{f(rc):10.2f}  {f(ra):15.2f}")


if __name__ == "__main__":
    sys.exit(main())
