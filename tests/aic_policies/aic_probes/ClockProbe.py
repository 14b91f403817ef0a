# ruff: noqa: N999  (module named like its class, as the challenge loads policies)
"""Spends wall time between calls and reports how far the simulated clock moved."""

import time

from aic_model.policy import Policy


class ClockProbe(Policy):
    def insert_cable(self, task, get_observation, move_robot, send_feedback):
        t0 = self.time_now()
        busy = time.perf_counter() + 0.3
        while time.perf_counter() < busy:  # 0.3 s of "perception" without a call
            pass
        t1 = self.time_now()
        self.sleep_for(0.5)
        t2 = self.time_now()
        obs = get_observation()
        stamp = obs.center_image.header.stamp
        send_feedback(f"{(t1 - t0).nanoseconds} {(t2 - t1).nanoseconds} {stamp.sec} {stamp.nanosec}")
        return False
