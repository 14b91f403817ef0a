# ruff: noqa: N999  (module named like its class, as the challenge loads policies)
"""Reads the three images of an observation between two clock readings: the bridge's rendering is not
the policy's computation, so it must not cost task time."""

import numpy as np
from aic_model.policy import Policy


class ImageProbe(Policy):
    def insert_cable(self, task, get_observation, move_robot, send_feedback):
        obs = get_observation()
        t0 = self.time_now()
        pixels = [
            np.frombuffer(getattr(obs, f"{n}_image").data, np.uint8) for n in ("left", "center", "right")
        ]
        t1 = self.time_now()
        info = obs.center_camera_info
        send_feedback(
            f"{(t1 - t0).nanoseconds} {sum(p.size for p in pixels)} {info.width} {info.height} {info.k[0]}"
        )
        return False
