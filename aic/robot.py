"""insertkit's `RobotIO` (`insertkit.robot_io`) over a challenge policy's callbacks, and nothing else.

What `StagedPolicy` hands insertkit's staged pipeline: the task from the `Task` goal, the clock from
`time_now`/`sleep_for`, the TCP pose and twist from `controller_state` (base_link, taken to the world by
the cell's configured `world_T_base`), the wrist F/T from `wrist_wrench` less `fts_tare_offset`, the images
from the three `sensor_msgs/Image`s, the calibration from a file (or the nominal rig), the configured
grasp and the hand's CAD from insertkit's own models, and `move` as `MotionUpdate`s through `move_robot`.
No ground truth: there is no insertion event either, so `done` is what a policy can see of it, the arm
held static by the engine after an insertion (joints unchanged over `freeze_s` while commanded).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any, cast

import numpy as np
from numpy.typing import NDArray

from insertkit.api import ImpedanceGains, Task
from insertkit.board.depths import ENTRANCE_DEPTH
from insertkit.board.grasp import NOMINAL_OFFSET, NOMINAL_RPY, configured_tcp_T_tip
from insertkit.calib.camera import CameraModel, nominal_rig
from insertkit.geometry_ctrl.standoff import interpolate_pose
from insertkit.transforms import Mat4, inv, make_T, quat_wxyz_to_rot

CAMERAS = ("left", "center", "right")


@dataclass(frozen=True)
class CellConfig:
    """What a real cell (here: the challenge's) is configured with, SI units."""

    world_T_base: Mat4  # the robot's base_link in the world the board top and calibration are in
    board_top_z: float  # m, world z of the board's tallest part (fixed geometry of the cell)
    cameras: Mapping[str, CameraModel] = field(default_factory=lambda: nominal_rig(1.0))  # full resolution
    grasp_offset: Mapping[str, tuple[float, float, float]] = field(
        default_factory=lambda: dict(NOMINAL_OFFSET)
    )
    grasp_rpy: tuple[float, float, float] = NOMINAL_RPY
    move_substeps: int = 5  # pose targets per move(): the controller applies a target as a step
    freeze_s: float = 0.25  # s of unchanged joints (while commanding) read as the engine's freeze
    seed: int = 0


def pose_matrix(pose: Any) -> Mat4:
    o, p = pose.orientation, pose.position
    return make_T(quat_wxyz_to_rot(np.array([o.w, o.x, o.y, o.z], dtype=float)), (p.x, p.y, p.z))


def task_of(msg: Any) -> Task:
    return Task(
        msg.id,
        msg.cable_type,
        msg.cable_name,
        msg.plug_type,
        msg.plug_name,
        msg.port_type,
        msg.port_name,
        msg.target_module_name,
        float(msg.time_limit),
    )


def _vec(v: Any) -> list[float]:
    return [v.x, v.y, v.z]


class CallbackCell:
    """See the module docstring. `policy` gives `time_now` and `sleep_for` (the challenge's Policy)."""

    def __init__(
        self,
        policy: Any,
        task: Any,
        get_observation: Callable[[], Any],
        move_robot: Callable[..., Any],
        send_feedback: Callable[[str], None],
        config: CellConfig,
        occluders: list[Any] | None = None,
    ) -> None:
        self._policy, self._get, self._move, self._feedback = (
            policy,
            get_observation,
            move_robot,
            send_feedback,
        )
        self.config = config
        self.task = task_of(task)
        self.plug_type = self.task.plug_type
        self.tcp_T_tip_nominal = configured_tcp_T_tip(
            self.plug_type, config.grasp_offset[self.plug_type], config.grasp_rpy
        )
        self.rng = np.random.default_rng(config.seed)
        self.stage_times: dict[str, float] = {}
        self._occluders = occluders or []
        self._t0 = self._policy.time_now()
        self._tare = np.zeros(6)
        self._held: tuple[float, NDArray[np.float64]] | None = None  # (since, joints) while unchanged
        obs = self._observation()
        self._commanded = self.world_T_tcp(obs)

    # --- clock and state ------------------------------------------------------------------------
    @property
    def time(self) -> float:
        return (self._policy.time_now() - self._t0).nanoseconds * 1e-9

    def _observation(self) -> Any:
        obs = self._get()
        while obs is None:  # before the first one arrives
            self._policy.sleep_for(0.05)
            obs = self._get()
        return obs

    @property
    def done(self) -> bool:
        """The arm is held static (the engine froze the end effector after an insertion)."""
        obs = self._observation()
        q = np.asarray(obs.joint_states.position, dtype=float)
        t = obs.joint_states.header.stamp.sec + obs.joint_states.header.stamp.nanosec * 1e-9
        if self._held is None or np.max(np.abs(q - self._held[1])) > 1e-9:
            self._held = (t, q)
            return False
        return t - self._held[0] >= self.config.freeze_s

    def world_T_tcp(self, obs: Any = None) -> Mat4:
        obs = obs if obs is not None else self._observation()
        return self.config.world_T_base @ pose_matrix(obs.controller_state.tcp_pose)

    def tcp_twist_world(self) -> NDArray[np.float64]:
        tw = self._observation().controller_state.tcp_velocity
        R = self.config.world_T_base[:3, :3]
        return np.concatenate([R @ _vec(tw.linear), R @ _vec(tw.angular)])

    def ft_raw(self) -> NDArray[np.float64]:
        w = self._observation().wrist_wrench.wrench
        return np.array(_vec(w.force) + _vec(w.torque))

    def ft_tared(self) -> NDArray[np.float64]:
        obs = self._observation()
        w, t = obs.wrist_wrench.wrench, obs.controller_state.fts_tare_offset.wrench
        published = np.array(_vec(t.force) + _vec(t.torque))
        return np.array(_vec(w.force) + _vec(w.torque)) - published - self._tare

    def tare(self, samples: int = 50) -> None:
        """The engine's tare service is blocked in the evaluation: a policy-side offset instead."""
        self._tare = self._tare + self.ft_tared()

    # --- images and geometry --------------------------------------------------------------------
    def render(self, camera: str, width: int | None = None, height: int | None = None) -> NDArray[np.uint8]:
        img = getattr(self._observation(), f"{camera}_image")
        rgb = np.frombuffer(img.data, dtype=np.uint8).reshape(img.height, img.width, 3)
        if width is None or height is None or (width, height) == (img.width, img.height):
            return rgb.copy()
        import cv2

        return cast(
            NDArray[np.uint8], cv2.resize(rgb, (int(width), int(height)), interpolation=cv2.INTER_AREA)
        )

    def calibration(self, scale: float = 1.0) -> dict[str, CameraModel]:
        return {n: c.scaled(scale) for n, c in self.config.cameras.items()}

    def gripper_occluders(self) -> list[Any]:
        return list(self._occluders)

    def entrance_depth(self) -> float:
        return ENTRANCE_DEPTH[self.plug_type]

    def board_top_z(self) -> float:
        return self.config.board_top_z

    # --- commands -------------------------------------------------------------------------------
    def move(self, world_T_target: Mat4, gains: ImpedanceGains | None = None, duration: float = 0.05) -> None:
        """Pose targets interpolated over `duration` in `move_substeps` steps, each a MotionUpdate."""
        from aic_control_interfaces.msg import MotionUpdate, TrajectoryGenerationMode
        from geometry_msgs.msg import Vector3, Wrench
        from std_msgs.msg import Header

        from insertkit.aic.convert import pose_msg

        g = gains or ImpedanceGains()
        K, D, _ = g.arrays
        n = max(1, int(self.config.move_substeps))
        start, goal = self._commanded, np.asarray(world_T_target, dtype=float)
        base_T_world = inv(self.config.world_T_base)
        for k in range(1, n + 1):
            target = interpolate_pose(start, goal, k / n)
            self._move(
                motion_update=MotionUpdate(
                    header=Header(frame_id="base_link", stamp=self._policy.time_now().to_msg()),
                    pose=pose_msg(base_T_world @ target),
                    target_stiffness=np.diag(K).flatten(),
                    target_damping=np.diag(D).flatten(),
                    feedforward_wrench_at_tip=Wrench(force=Vector3(), torque=Vector3()),
                    wrench_feedback_gains_at_tip=[0.0] * 6,
                    trajectory_generation_mode=TrajectoryGenerationMode(
                        mode=TrajectoryGenerationMode.MODE_POSITION
                    ),
                )
            )
            self._policy.sleep_for(duration / n)
        self._commanded = goal.copy()

    def mark_stage(self, name: str) -> None:
        """Stages go out as feedback (`stage <name>`), which the bridge's record keeps with their times."""
        self.stage_times[name] = self.time
        self._feedback(f"stage {name}")
