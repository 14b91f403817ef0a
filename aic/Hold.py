# ruff: noqa: N999  (named like its class: the challenge loads `policy` as module.Class)
"""`insertkit.aic.Hold`: the smallest challenge policy, a smoke test of a run. It reads one observation,
holds the TCP where it is for a second with the base class's default gains, and returns False (no task
end: Tier 3 = 0, no bonuses)."""

from __future__ import annotations

from typing import TYPE_CHECKING

from aic_model.policy import Policy

if TYPE_CHECKING:
    from aic_model.policy import GetObservationCallback, MoveRobotCallback, SendFeedbackCallback
    from aic_task_interfaces.msg import Task


class Hold(Policy):
    def insert_cable(
        self,
        task: Task,
        get_observation: GetObservationCallback,
        move_robot: MoveRobotCallback,
        send_feedback: SendFeedbackCallback,
    ) -> bool:
        obs = get_observation()
        while obs is None:
            self.sleep_for(0.05)
            obs = get_observation()
        send_feedback(f"holding; {len(obs.center_image.data)} bytes in the center image")
        self.set_pose_target(move_robot, obs.controller_state.tcp_pose)
        self.sleep_for(1.0)
        return False
