# ruff: noqa: N999  (module named like its class, as the challenge loads policies)
"""Imports a module the bridge does not provide."""

import rclpy.node  # noqa: F401
from aic_model.policy import Policy


class BadImport(Policy):
    def insert_cable(self, task, get_observation, move_robot, send_feedback):
        return True
