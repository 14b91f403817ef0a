# ruff: noqa: N999  (module named like its class, as the challenge loads policies)
"""Cartesian velocity mode: asks for 1 m/s along base y for 0.4 s (the controller clamps it to 0.25 m/s)
and reports how far the controller's reference pose moved."""

import numpy as np
from aic_control_interfaces.msg import MotionUpdate, TrajectoryGenerationMode
from aic_model.policy import Policy
from geometry_msgs.msg import Twist, Vector3
from std_msgs.msg import Header


class VelocityProbe(Policy):
    def insert_cable(self, task, get_observation, move_robot, send_feedback):
        y0 = get_observation().controller_state.reference_tcp_pose.position.y
        move_robot(
            motion_update=MotionUpdate(
                header=Header(frame_id="base_link"),
                velocity=Twist(linear=Vector3(y=1.0), angular=Vector3()),
                target_stiffness=np.diag([200.0] * 3 + [50.0] * 3).flatten(),
                target_damping=np.diag([60.0] * 3 + [10.0] * 3).flatten(),
                trajectory_generation_mode=TrajectoryGenerationMode(
                    mode=TrajectoryGenerationMode.MODE_VELOCITY
                ),
            )
        )
        self.sleep_for(0.4)
        move_robot(
            motion_update=MotionUpdate(
                header=Header(frame_id="base_link"),
                target_stiffness=np.diag([200.0] * 3 + [50.0] * 3).flatten(),
                target_damping=np.diag([60.0] * 3 + [10.0] * 3).flatten(),
                trajectory_generation_mode=TrajectoryGenerationMode(
                    mode=TrajectoryGenerationMode.MODE_VELOCITY
                ),
            )
        )
        self.sleep_for(0.1)
        state = get_observation().controller_state
        send_feedback(f"{state.reference_tcp_pose.position.y - y0:.6f} {state.target_mode.mode}")
        return True
