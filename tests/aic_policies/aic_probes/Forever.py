# ruff: noqa: N999  (module named like its class, as the challenge loads policies)
"""Never returns and swallows every Exception: the engine's time limit must still end it."""

from aic_model.policy import Policy


class Forever(Policy):
    def insert_cable(self, task, get_observation, move_robot, send_feedback):
        while True:
            try:
                self.sleep_for(0.5)
            except Exception:
                pass
