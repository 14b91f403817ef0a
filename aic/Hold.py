# ruff: noqa: N999  (named like its class: the challenge loads `policy` as module.Class)
"""`insertkit.aic.Hold`: the smallest challenge policy, a smoke test of a run. It reads one observation,
holds the TCP where it is for a second with the base class's default gains, and returns False (no task
end: Tier 3 = 0, no bonuses)."""

from aic_model.policy import Policy


class Hold(Policy):
    def insert_cable(self, task, get_observation, move_robot, send_feedback):
        obs = get_observation()
        while obs is None:
            self.sleep_for(0.05)
            obs = get_observation()
        send_feedback(f"holding; {len(obs.center_image.data)} bytes in the center image")
        self.set_pose_target(move_robot, obs.controller_state.tcp_pose)
        self.sleep_for(1.0)
        return False
