"""The staged pipeline's failure starts: HIL-SERL's S1 and S2 (`lastmile.training.scenarios`) applied to a
staged episode, so the last mile starts from them after the deployable estimators and the approach ran.

- `s2` (the plug misoriented in the grasp): right after the in-hand estimate, the plug slips in the hand
  by the scenario's tilt about its tip; the estimate was taken before, so it does not know it, and the
  geometry carries the tilted plug to the handoff on the estimated axis.
- `s1` (the tip pressed on the port face beside the mouth): at the handoff the arm moves the tip to the
  scenario's lateral offset from the true axis, `s1_standoff` before the face, tares, and drives the
  command `s1_press` past the mouth plane (as `sim.env.LastMileEnv` does); the handoff then believes the
  tip sits on the port axis (`lastmile.training.rollout.estimated_axis`), as an estimate off by the offset
  would have it.

Both read the simulator's truth to set the start up (the true port, the true grasp): an evaluation set-up
that no policy sees. The draw comes from the trial's own stream (`trial_stream`, keyed `START_KEY`), so the
other draws of the episode are unchanged and the same seed gives the same start.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, cast

import mujoco
import numpy as np

from insertkit.episodes.estimators import trial_stream, truth_of
from insertkit.geometry_ctrl.standoff import ApproachConfig, axis_offset, plan_move, standoff_tcp_target
from insertkit.lastmile.training.scenarios import SCENARIOS, ScenarioConfig, scenario_start
from insertkit.robot_io import Oracle, RobotIO
from insertkit.sim.env import StartOffset
from insertkit.transforms import Mat4, inv, quat_wxyz_to_rot, rot_to_quat_wxyz, so3_log

START_KEY = 17  # keys the start's draw in the trial's streams (the estimators use others)
STARTS = ("nominal", *SCENARIOS)


def draw_start(name: str, cell: RobotIO, config: ScenarioConfig | None = None) -> StartOffset:
    """Scenario `name`'s start for this trial (the same seed, the same start)."""
    return scenario_start(name, trial_stream(cell, START_KEY), config or ScenarioConfig())


def slip_grasp(truth: Oracle, grasp_offset: Mat4) -> None:
    """The plug turns in the hand by `grasp_offset` (tip_T_tip'): its body in the gripper and the true
    grasp both move, as a plug built misoriented in the grasp would sit (`Workcell(grasp_offset=...)`)."""
    m, d = truth.model, truth.data
    body = m.body("plug").id
    parent_T_plug = np.eye(4)
    parent_T_plug[:3, :3] = quat_wxyz_to_rot(m.body_quat[body])
    parent_T_plug[:3, 3] = m.body_pos[body]
    moved = parent_T_plug @ grasp_offset
    m.body_pos[body] = moved[:3, 3]
    m.body_quat[body] = rot_to_quat_wxyz(moved[:3, :3])
    mujoco.mj_forward(m, d)
    truth.tcp_T_tip_true = truth.tcp_T_tip_true @ grasp_offset


@dataclass(frozen=True)
class PressSetup:
    """How the S1 start is reached from the handoff pose."""

    approach: ApproachConfig = ApproachConfig()
    travel_gains: Any = None  # the pipeline's travel gains (None: the cell's default)
    press_gains: Any = None  # the last mile's gains (the contact's stiffness, as the env presses)
    policy_dt: float = 0.05  # s
    press_s: float = 0.4  # s over which the command is driven past the mouth plane (as the env)
    hold_s: float = 0.2  # s held pressed before the last mile starts
    settle_s: float = 0.5  # s held at the placed pose at most before the tare


def press_on_face(cell: RobotIO, truth: Oracle, start: StartOffset, setup: PressSetup) -> Mat4:
    """S1: from the handoff pose, put the tip `start.lateral` off the true axis `start.standoff` before
    the mouth (a leg to 5 mm before it, then a slow one), tare, then drive the command `start.press` past
    the mouth plane along the true axis and hold. Returns the commanded TCP target the last mile starts
    from."""
    port, E, tcp_T_tip = truth.port().world_T_port, cell.entrance_depth(), truth.tcp_T_tip_true
    assert start.lateral is not None  # an S1 start (the caller checks)
    standoff = float(cast(float, start.standoff))  # S1 starts set it (lastmile.training.scenarios)
    lateral = cast(tuple[float, float], tuple(float(v) for v in start.lateral))
    above = standoff_tcp_target(port, tcp_T_tip, E, 0.005, lateral)
    placed = standoff_tcp_target(port, tcp_T_tip, E, standoff, lateral)
    commanded = cell.world_T_tcp()
    for goal, min_time in ((above, 1.0), (placed, 0.5)):  # slow over the last millimetres: no early touch
        for _, target in plan_move(commanded, goal, setup.approach, "lastmile", min_time).targets(
            setup.policy_dt
        ):
            cell.move(target, setup.travel_gains, setup.policy_dt)
        commanded = goal
    held = 0.0
    while held < setup.settle_s and np.linalg.norm((inv(placed) @ cell.world_T_tcp())[:3, 3]) > 2e-4:
        cell.move(placed, setup.travel_gains, setup.policy_dt)
        held += setup.policy_dt
    cell.tare()
    axis = port[:3, 2]
    n = max(1, round(setup.press_s / setup.policy_dt))
    target = placed
    for k in range(1, n + 1):
        target = placed.copy()
        target[:3, 3] += axis * (standoff + start.press) * k / n
        cell.move(target, setup.press_gains, setup.policy_dt)
    cell.move(target, setup.press_gains, setup.hold_s)
    return target


def start_record(name: str, start: StartOffset, cell: RobotIO, truth: Oracle) -> dict[str, Any]:
    """What the start drew and where the tip truly is when the last mile takes over (for the record)."""
    out: dict[str, Any] = {"name": name}
    if start.lateral is not None:
        out["drawn_lateral_mm"] = float(np.hypot(*start.lateral) * 1e3)
        out["press_mm"] = float(start.press * 1e3)
    if start.grasp_offset is not None:
        out["drawn_tilt_deg"] = float(np.rad2deg(np.linalg.norm(so3_log(start.grasp_offset[:3, :3]))))
    o = axis_offset(truth.world_T_tip(), truth.port().world_T_port, cell.entrance_depth())
    out["tip_lateral_mm"] = o.lateral_norm * 1e3
    out["tip_standoff_mm"] = o.standoff * 1e3
    out["tip_axis_angle_deg"] = float(np.rad2deg(o.axis_angle))
    out["force_n"] = float(np.linalg.norm(cell.ft_tared()[:3]))
    return out


def start_truth(cell: RobotIO, name: str) -> Oracle:
    """The cell's oracle, which a failure start needs to be set up (a real cell has none)."""
    return truth_of(cell, f"--start {name}")


__all__ = [
    "STARTS",
    "PressSetup",
    "draw_start",
    "press_on_face",
    "slip_grasp",
    "start_record",
    "start_truth",
]
