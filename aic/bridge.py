"""The cell side of a run: the challenge's engine, `aic_model` node and controller around one Workcell.

`CellBridge` owns the simulated clock and everything a policy's callbacks reach:

- the clock: `now` is the challenge's ROS sim time, the time since the simulator launched: the cell's
  time plus the sim time the engine spends before it sends the goal (`clock_at_goal`); `sleep_for(d)` runs
  the cell for `d`. The challenge's simulation runs in real time, so a policy's computation costs task time
  there; here the wall time a policy spends between two calls is charged to the simulated clock at the
  next call (`BridgeOptions.charge_wall_time`);
- observations at 20 Hz: the state is stored at every 1/20 s tick and the latest one is rendered (three
  wrist images) only when the policy asks for it, so a policy that never looks pays no rendering;
- `move_robot`: a `MotionUpdate` or `JointMotionUpdate` goes to the challenge's controller
  (`geometry_ctrl.aic_controller`), switching its target mode as the node does;
- the insertion event freezes the arm (the engine makes the end effector static): the clock goes on, the
  physics does not;
- the task's time limit: the goal is cancelled (`GoalCanceled`, a BaseException so a policy's
  `except Exception` cannot swallow it);
- the ground-truth TF frames, only with `ground_truth`.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from insertkit.aic import convert
from insertkit.geometry_ctrl.aic_controller import AicController, TargetMode
from insertkit.sim.workcell import CONTROL_DT, Workcell
from insertkit.sim.world import WORLD_T_ROBOT_BASE
from insertkit.transforms import Mat4, inv

OBSERVATION_RATE_HZ = 20.0
# Sim seconds aic_engine waits on the sim clock before the first goal (intrinsic-dev/aic
# aic_engine/src/aic_engine.cpp, the steps of ../shared/reference/aic_task_board.md section 5): 1 s after it
# checks that the configured model rejects a goal, and 0.1 s after the cable spawns; its settle wait (all
# |joint velocity| < 1e-3) ends at once in the cell, whose arm never moves faster under the plug. The launch
# before the engine starts (simulator, robot spawn, controller spawners, model discovery) adds sim time
# the reference gives no number for: `BridgeOptions.clock_at_goal_s` sets the whole reading instead.
ENGINE_WAITS_S = 1.0 + 0.1
STAGE_FEEDBACK = "stage "  # feedback that names a stage (insertkit.aic.StagedPolicy sends it)
TICK_CYCLES = round(1.0 / (OBSERVATION_RATE_HZ * CONTROL_DT))  # control cycles per observation (25)


class GoalCanceled(BaseException):
    """The engine cancelled the goal (time limit): unwinds the policy whatever it catches."""


@dataclass(frozen=True)
class BridgeOptions:
    ground_truth: bool = False
    charge_wall_time: bool = True
    time_limit_s: float | None = None  # None: the task's own limit
    echo_log: bool = False
    # What the node's clock reads when the goal is sent; None: `default_clock_at_goal` of the cell.
    clock_at_goal_s: float | None = None


def default_clock_at_goal(cell_settle_s: float) -> float:
    """The clock at the goal when no reading is given: the engine's sim-time waits (`ENGINE_WAITS_S`) plus
    the cell's own run before the goal (`Workcell.reset`'s settle, simulated time that passed too)."""
    return ENGINE_WAITS_S + float(cell_settle_s)


@dataclass
class Snapshot:
    """The cell's state at one 20 Hz tick: what that tick's Observation is made of."""

    t: float
    qpos: np.ndarray
    qvel: np.ndarray
    ft_raw: np.ndarray
    tare_tcp: np.ndarray
    base_T_tcp: Mat4
    twist_base: np.ndarray
    base_T_ref: Mat4
    tcp_error: np.ndarray
    mode: int
    joint_ref: np.ndarray
    gripper: float  # m, the finger joint (`convert.GRIPPER_JOINT`)


@dataclass
class BridgeStats:
    charged_wall_s: float = 0.0  # simulated seconds charged for the policy's own computation
    observations: int = 0  # distinct observations the policy received
    images_rendered: int = 0  # wrist images it read (rendered on first read)
    motion_updates: int = 0
    joint_motion_updates: int = 0
    dropped_commands: int = 0
    mode_switches: int = 0
    feedback: list[str] = field(default_factory=list)

    def to_json(self) -> dict[str, Any]:
        return {**self.__dict__, "feedback": self.feedback[:50]}


class CellBridge:
    def __init__(self, cell: Workcell, options: BridgeOptions, log: Callable[[str, str], None]) -> None:
        self.cell = cell
        self.options = options
        self.log = log  # (level, message): the policy's own logger, as the node logs there
        self.stats = BridgeStats()
        self._gripper = convert.gripper_position(cell.trial.cable.cable_type)
        given = options.clock_at_goal_s
        self.clock_at_goal = default_clock_at_goal(cell.t0) if given is None else float(given)
        self.controller = AicController(cell.kin, CONTROL_DT)
        self.controller.hold(cell.data.qpos[:6].copy())
        self.node_mode = TargetMode.UNSPECIFIED  # the node's idea of the mode, as aic_model keeps it
        cell.torque_law = self._torque
        import mujoco  # after insertkit.sim, which chooses MuJoCo's GL backend before its first import

        self._render_data = mujoco.MjData(cell.model)
        self._snapshot: Snapshot | None = None
        self._observation: Any = None
        self._observed_t: float | None = None
        self._rendered_t: float | None = None
        self._render_wall = 0.0  # s the bridge spent rendering since the last callback returned
        self._left_at: float | None = None
        self._last_tcp_stamp: Any = None
        self._cycles = 0  # control cycles since the goal was sent
        self._carry = 0.0  # s of simulated time owed that is less than a control cycle
        self._take_snapshot()

    # --- clock ------------------------------------------------------------------------------------
    def now(self) -> float:
        """The node's clock: sim seconds since the simulator launched (stamps, `time_now`, TF)."""
        return self.clock_at_goal + self.cell.time

    def elapsed(self) -> float:
        """Seconds since the goal was sent (the task's time limit counts these)."""
        return self.cell.time

    def time_limit(self) -> float:
        limit = self.options.time_limit_s
        return float(self.cell.task.time_limit if limit is None else limit)

    def advance(self, seconds: float) -> None:
        """Run the cell for `seconds` of simulated time in whole control cycles (a remainder is carried to
        the next call), storing the observation state at every 20 Hz tick on the way."""
        cell = self.cell
        self._carry += max(0.0, float(seconds))
        n = int(self._carry / CONTROL_DT + 1e-9)
        self._carry -= n * CONTROL_DT
        while n > 0:
            left = self.time_limit() - self.elapsed()
            if left <= 1e-9:
                raise GoalCanceled(f"time limit {self.time_limit():g} s reached")
            k = min(
                n, TICK_CYCLES - self._cycles % TICK_CYCLES, max(1, int(np.ceil(left / CONTROL_DT - 1e-9)))
            )
            t0 = cell.data.time
            if cell.event is None:
                cell.run(k * CONTROL_DT)  # returns early when the insertion event fires
            # After the event the end effector is frozen (the engine makes it static): time runs on, physics not.
            cell.data.time = max(cell.data.time, t0 + k * CONTROL_DT)
            self._cycles += k
            n -= k
            if self._cycles % TICK_CYCLES == 0:
                self._take_snapshot()

    def enter(self) -> None:
        """At every callback: charge the wall time the policy spent since the last one returned, less
        the bridge's own rendering of images it read in between (the challenge renders in the simulator)."""
        if self.options.charge_wall_time and self._left_at is not None:
            spent = max(0.0, time.perf_counter() - self._left_at - self._render_wall)
            self._left_at = None
            self._render_wall = 0.0
            self.stats.charged_wall_s += spent
            self.advance(spent)
        elif self.elapsed() >= self.time_limit():
            raise GoalCanceled(f"time limit {self.time_limit():g} s reached")

    def leave(self) -> None:
        self._left_at = time.perf_counter()

    # --- observations -----------------------------------------------------------------------------
    def _take_snapshot(self) -> None:
        cell, c = self.cell, self.controller
        base_T_world = inv(WORLD_T_ROBOT_BASE)
        R_bw = base_T_world[:3, :3]
        frozen = cell.event is not None  # the engine holds the arm static: it reads zero velocity
        tw = np.zeros(6) if frozen else cell.tcp_twist_world()
        q = cell.data.qpos[:6].copy()
        joint_ref = c.joint.q.copy() if (c.mode == TargetMode.JOINT and c.joint is not None) else q
        R_sensor_world = cell.data.site_xmat[cell.ft_site].reshape(3, 3).T
        tare = cell._ft_tare_world  # the world-fixed tare aic_controller publishes (no accessor yet)
        self._snapshot = Snapshot(
            t=self.now(),
            qpos=cell.data.qpos.copy(),
            qvel=np.zeros_like(cell.data.qvel) if frozen else cell.data.qvel.copy(),
            ft_raw=cell.ft_raw(),
            tare_tcp=np.concatenate([R_sensor_world @ tare[:3], R_sensor_world @ tare[3:]]),
            base_T_tcp=base_T_world @ cell.world_T_tcp(),
            twist_base=np.concatenate([R_bw @ tw[:3], R_bw @ tw[3:]]),
            base_T_ref=(
                c.base_T_ref if c.base_T_ref is not None else base_T_world @ cell.world_T_tcp()
            ).copy(),
            tcp_error=c.last_error.copy(),
            mode=int(c.mode),
            joint_ref=joint_ref,
            gripper=self._gripper,
        )

    def observation(self) -> Any:
        """The latest 20 Hz Observation (the same object until the next tick, as the node keeps it); its
        images are rendered from the tick's stored state when the policy first reads them."""
        snap = self._snapshot
        assert snap is not None  # taken in __init__
        if self._observation is not None and self._observed_t == snap.t:
            return self._observation
        self._observation = convert.observation(
            snap, lambda name: self._render(snap, name), self.cell.spec.cameras
        )
        self._observed_t = snap.t
        self.stats.observations += 1
        return self._observation

    def _render(self, snap: Snapshot, camera: str) -> bytes:
        """Called when the policy reads an image's data (outside a callback): its wall time is the
        bridge's, not the policy's, so `enter` does not charge it."""
        import mujoco

        t0 = time.perf_counter()

        d = self._render_data
        if self._rendered_t != snap.t:
            d.qpos[:], d.qvel[:] = snap.qpos, snap.qvel
            mujoco.mj_forward(self.cell.model, d)
            self._rendered_t = snap.t
        self.stats.images_rendered += 1
        pixels = np.ascontiguousarray(self.cell.render(camera, data=d), dtype=np.uint8).tobytes()
        self._render_wall += time.perf_counter() - t0
        return pixels

    # --- commands ---------------------------------------------------------------------------------
    def move_robot(self, motion_update: Any = None, joint_motion_update: Any = None) -> bool:
        if motion_update is not None and joint_motion_update is not None:
            self.log(
                "error",
                "motion_update and joint_motion_update cannot both be provided simultaneously to move_robot().",
            )
            return False
        if motion_update is None and joint_motion_update is None:
            self.log("error", "Either motion_update or joint_motion_update must be provided.")
            return False
        want = TargetMode.CARTESIAN if motion_update is not None else TargetMode.JOINT
        if self.node_mode != want:
            self.log("info", f"Setting {'cartesian' if want == TargetMode.CARTESIAN else 'joint'} mode...")
            self.controller.set_mode(want, self.cell.data.qpos[:6].copy())
            self.node_mode = want
            self.stats.mode_switches += 1
            self.log("info", "Successfully set target mode")
        try:
            if motion_update is not None:
                self.stats.motion_updates += 1
                cmd = convert.cartesian_command(motion_update, self._base_T_tcp, self._last_tcp_stamp)
                if cmd is None:
                    return True  # MODE_UNSPECIFIED, or a repeated gripper/tcp offset: ignored
                if motion_update.header.frame_id == convert.TCP_FRAME:
                    self._last_tcp_stamp = convert.stamp_key(motion_update.header.stamp)
                self.controller.command_cartesian(cmd)
            else:
                self.stats.joint_motion_updates += 1
                self.controller.command_joint(convert.joint_target(joint_motion_update))
        except ValueError as exc:  # the controller drops a malformed command; the policy is not told
            self.stats.dropped_commands += 1
            self.log("warn", f"aic_controller dropped the command: {exc}")
        return True

    def _base_T_tcp(self) -> Mat4:
        return inv(WORLD_T_ROBOT_BASE) @ self.cell.world_T_tcp()

    def _torque(self, q: np.ndarray, dq: np.ndarray) -> np.ndarray:
        # aic_controller feeds back the tared sensor reading itself, in the published convention (Gazebo's
        # default child_to_parent: what the tool side applies to the sensor), which is the cell's ft_raw.
        return self.controller.torque(q, dq, self.cell.ft_tared())

    def send_feedback(self, message: str) -> None:
        text = str(message)
        self.stats.feedback.append(text)
        if text.startswith(
            STAGE_FEEDBACK
        ):  # insertkit's StagedPolicy names its stages: the record keeps them
            self.cell.mark_stage(text[len(STAGE_FEEDBACK) :].strip())

    # --- ground truth -----------------------------------------------------------------------------
    def ground_truth_frames(self) -> dict[str, Callable[[], Mat4]]:
        """The frames the challenge publishes with `ground_truth:=true`, each world_T_frame, read live."""
        cell, task = self.cell, self.cell.task
        frames: dict[str, Callable[[], Mat4]] = {
            "world": lambda: np.eye(4),
            "base_link": lambda: WORLD_T_ROBOT_BASE.copy(),
            "gripper/tcp": cell.world_T_tcp,
            f"{task.cable_name}/{task.plug_name}_link": cell.world_T_tip,
        }
        for (module, port), info in cell.spec.ports.items():
            frames[f"task_board/{module}/{port}_link"] = info.world_T_port.copy
        return frames
