"""The `aic_model.policy` stand-in: `Policy`, the callback types, `set_pose_target`'s defaults.

Executed as the module `aic_model.policy` inside `insertkit aic run` (the stand-in finder loads this file
under that name, so its message imports resolve to the run's stand-ins); never imported as
`insertkit.aic.policy_base` (outside a run these imports do not exist). Written from the challenge's
`policy.py`: the same names, signatures and defaults.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Callable
from typing import Any, Protocol

import numpy as np
from aic_control_interfaces.msg import JointMotionUpdate, MotionUpdate, TrajectoryGenerationMode
from aic_model_interfaces.msg import Observation
from aic_task_interfaces.msg import Task
from geometry_msgs.msg import Pose, Vector3, Wrench
from rclpy.duration import Duration
from std_msgs.msg import Header

GetObservationCallback = Callable[[], Observation]
SendFeedbackCallback = Callable[[str], None]

# set_pose_target's defaults (the challenge's): stiffness and damping diagonals, wrench feedback gains.
DEFAULT_STIFFNESS = (90.0, 90.0, 90.0, 50.0, 50.0, 50.0)
DEFAULT_DAMPING = (50.0, 50.0, 50.0, 20.0, 20.0, 20.0)
DEFAULT_WRENCH_FEEDBACK = (0.5, 0.5, 0.5, 0.0, 0.0, 0.0)


class MoveRobotCallback(Protocol):
    """Either a Cartesian `motion_update` or a joint-space `joint_motion_update`, not both."""

    def __call__(
        self, motion_update: MotionUpdate = None, joint_motion_update: JointMotionUpdate = None
    ) -> None: ...


class Policy(ABC):
    def __init__(self, parent_node: Any) -> None:
        self._parent_node = parent_node
        self.get_logger().info("Policy.__init__()")

    def get_logger(self) -> Any:
        return self._parent_node.get_logger()

    def get_clock(self) -> Any:
        return self._parent_node.get_clock()

    def time_now(self) -> Any:
        """The node's clock (the simulated one)."""
        return self.get_clock().now()

    def sleep_for(self, duration_sec: float) -> None:
        """Sleep on the node's clock: the cell runs for `duration_sec`."""
        self.get_clock().sleep_for(Duration(seconds=duration_sec))

    def set_pose_target(self, move_robot: MoveRobotCallback, pose: Pose, frame_id: str = "base_link") -> None:
        """`move_robot` with a MotionUpdate to `pose` and the challenge's default gains."""
        motion_update = MotionUpdate(
            header=Header(frame_id=frame_id, stamp=self._parent_node.get_clock().now().to_msg()),
            pose=pose,
            target_stiffness=np.diag(DEFAULT_STIFFNESS).flatten(),
            target_damping=np.diag(DEFAULT_DAMPING).flatten(),
            feedforward_wrench_at_tip=Wrench(
                force=Vector3(x=0.0, y=0.0, z=0.0), torque=Vector3(x=0.0, y=0.0, z=0.0)
            ),
            wrench_feedback_gains_at_tip=list(DEFAULT_WRENCH_FEEDBACK),
            trajectory_generation_mode=TrajectoryGenerationMode(mode=TrajectoryGenerationMode.MODE_POSITION),
        )
        try:
            move_robot(motion_update=motion_update)
        except Exception as ex:  # the challenge's base class logs and goes on
            self.get_logger().info(f"move_robot exception: {ex}")

    @abstractmethod
    def insert_cable(
        self,
        task: Task,
        get_observation: GetObservationCallback,
        move_robot: MoveRobotCallback,
        send_feedback: SendFeedbackCallback,
    ) -> bool:
        """Called when the engine requests the insert_cable task."""
