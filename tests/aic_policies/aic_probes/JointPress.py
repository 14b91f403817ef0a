# ruff: noqa: N999  (module named like its class, as the challenge loads policies)
"""Joint mode: lowers the arm into the table with stiff joints (the challenge's WallPresser idea), then
reports the joint state the observation carries."""

from aic_control_interfaces.msg import JointMotionUpdate, TrajectoryGenerationMode
from aic_model.policy import Policy
from trajectory_msgs.msg import JointTrajectoryPoint


class JointPress(Policy):
    def insert_cable(self, task, get_observation, move_robot, send_feedback):
        # The arm's joints only: joint_states ends with the gripper's, which the controller does not drive.
        target = list(get_observation().joint_states.position)[:6]
        target[1] -= 0.6  # shoulder lift: the tool goes down into the board and the table
        move_robot(
            joint_motion_update=JointMotionUpdate(
                target_state=JointTrajectoryPoint(positions=target),
                target_stiffness=[800.0, 800.0, 800.0, 200.0, 200.0, 200.0],
                target_damping=[80.0, 80.0, 80.0, 20.0, 20.0, 20.0],
                trajectory_generation_mode=TrajectoryGenerationMode(
                    mode=TrajectoryGenerationMode.MODE_POSITION
                ),
            )
        )
        self.sleep_for(3.0)
        obs = get_observation()
        state = obs.controller_state
        send_feedback(f"mode {state.target_mode.mode}")  # the controller switched to joint mode
        send_feedback("q " + " ".join(f"{v:.4f}" for v in obs.joint_states.position))
        send_feedback("target " + " ".join(f"{v:.4f}" for v in target))
        return True
