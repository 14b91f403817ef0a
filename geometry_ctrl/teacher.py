"""The privileged teacher: solves a trial from ground truth, as the challenge's CheatCode policy does.

It reads the true port pose and the true plug-in-hand pose (never available to a deployed policy),
turns the wrist so the plug axis matches the port axis, moves on a minimum-jerk path to a point on the
port axis above the mouth, then descends compliantly along the axis with a small lateral integrator on
the true tip error, presses gently past the port bottom and waits for the insertion event.
It exists to prove the world can be solved and to record demonstrations.

It is a whole-episode policy (`insert(cell) -> bool`), not a last-mile plugin, so it lives here, with the
geometry it is made of, rather than in `lastmile/`. It reads nothing but the cell it is handed, through
the methods `TeacherCell` lists (the simulated `insertkit.sim.workcell.Workcell` has them all); typing the
argument with that protocol instead of `Workcell` keeps geometry_ctrl below sim in the layering, and says
exactly which ground truth the teacher reads.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np
from numpy.typing import NDArray

from insertkit.api import ImpedanceGains
from insertkit.geometry_ctrl.standoff import interpolate_pose, min_jerk, standoff_tcp_target
from insertkit.transforms import Mat4, so3_log, translation


class TeacherCell(Protocol):
    """What the teacher reads and commands: a simulated cell's ground truth (true port, true grasp, true
    tip pose, the board's height, the insertion event) and its motion command."""

    tcp_T_tip_true: Mat4  # the true plug pose in the hand
    event: Any  # the insertion event, None until it fires

    def port(self, module: str | None = None, port: str | None = None) -> Any: ...  # `.world_T_port`

    def entrance_depth(self) -> float: ...

    def board_top_z(self) -> float: ...

    def tip_in_port(self, module: str | None = None, port: str | None = None) -> NDArray[np.float64]: ...

    def world_T_tcp(self) -> Mat4: ...

    def mark_stage(self, name: str) -> None: ...

    def move(
        self, world_T_target: Mat4, gains: ImpedanceGains | None = None, duration: float = 0.05
    ) -> None: ...


@dataclass(frozen=True)
class TeacherConfig:
    approach_height: float = 0.03  # m above the mouth, on the port axis
    clearance: float = 0.04  # m the tip keeps above the board's tallest part while it travels sideways
    travel_speed: float = 0.10  # m/s, average over the minimum-jerk move
    min_travel_time: float = 1.2  # s
    descent_speed: float = 0.015  # m/s until just above the mouth
    insert_speed: float = 0.010  # m/s inside the port
    press_depth: float = 0.003  # m past the port bottom: presses with about K * press_depth
    policy_dt: float = 0.05  # s, 20 Hz like the cell's observations
    lateral_gain: float = 0.15  # integrator gain on the true lateral tip error (CheatCode uses 0.15)
    lateral_windup: float = 0.005  # m
    hold_timeout: float = 3.0  # s waiting at the bottom for the 1 s touch event
    lateral_offset: tuple[float, float] = (0.0, 0.0)  # m, a deliberate descent error (jam studies)
    free_gains: ImpedanceGains = ImpedanceGains.uniform(800.0, 40.0, 110.0, 3.0)
    insert_gains: ImpedanceGains = ImpedanceGains.uniform(800.0, 12.0, 110.0, 1.0)


class PrivilegedTeacher:
    """Full-episode policy: `insert(cell)` drives the cell and returns True like `insert_cable`."""

    name = "teacher"

    def __init__(self, config: TeacherConfig | None = None, target: tuple[str, str] | None = None) -> None:
        self.config = config or TeacherConfig()
        self.target = (
            target  # (module, port) to insert into instead of the task's (tests, wrong-port studies)
        )

    @property
    def _target(self) -> tuple[str | None, str | None]:
        return self.target or (None, None)

    def tcp_goal(self, cell: TeacherCell, depth_past_mouth: float, lateral: np.ndarray | None = None) -> Mat4:
        """TCP pose that puts the true tip on the port axis, `depth_past_mouth` beyond the mouth (a standoff
        of `-depth_past_mouth`)."""
        port = cell.port(*self._target).world_T_port
        offset = (0.0, 0.0) if lateral is None else (float(lateral[0]), float(lateral[1]))
        return standoff_tcp_target(
            port, cell.tcp_T_tip_true, cell.entrance_depth(), -depth_past_mouth, offset
        )

    def insert(self, cell: TeacherCell) -> bool:
        c = self.config
        cell.mark_stage("approach")
        start = cell.world_T_tcp()
        # Travel sideways with the tip above the tallest part of the board, then come down the port axis.
        mouth_z = (cell.port(*self._target).world_T_port @ translation(0, 0, -cell.entrance_depth()))[2, 3]
        safe_height = max(c.approach_height, cell.board_top_z() + c.clearance - mouth_z)
        high = self.tcp_goal(cell, -safe_height)
        self._min_jerk_move(cell, start, high)
        if safe_height > c.approach_height:
            self._min_jerk_move(cell, high, self.tcp_goal(cell, -c.approach_height))
        cell.mark_stage("descend")
        self._descend(cell)
        return True

    def _min_jerk_move(self, cell: TeacherCell, a: Mat4, b: Mat4) -> None:
        c = self.config
        dist = np.linalg.norm(b[:3, 3] - a[:3, 3])
        angle = np.linalg.norm(so3_log(b[:3, :3] @ a[:3, :3].T))
        duration = max(c.min_travel_time, dist / c.travel_speed, angle / 0.8)
        steps = max(1, int(np.ceil(duration / c.policy_dt)))
        for k in range(1, steps + 1):
            cell.move(interpolate_pose(a, b, min_jerk(k / steps)), c.free_gains, c.policy_dt)

    def _descend(self, cell: TeacherCell) -> None:
        c = self.config
        E = cell.entrance_depth()
        depth, correction = -c.approach_height, np.zeros(2)
        offset = np.asarray(c.lateral_offset, dtype=float)
        final_depth = E + c.press_depth
        while depth < final_depth and cell.event is None:
            speed = c.descent_speed if depth < -0.003 else c.insert_speed
            depth = min(final_depth, depth + speed * c.policy_dt)
            err = cell.tip_in_port(*self._target)[:2, 3] - offset  # true lateral tip error, port frame
            correction = np.clip(correction - c.lateral_gain * err, -c.lateral_windup, c.lateral_windup)
            cell.move(self.tcp_goal(cell, depth, correction + offset), c.insert_gains, c.policy_dt)
        waited = 0.0
        while cell.event is None and waited < c.hold_timeout:
            cell.move(self.tcp_goal(cell, final_depth, correction + offset), c.insert_gains, c.policy_dt)
            waited += c.policy_dt
