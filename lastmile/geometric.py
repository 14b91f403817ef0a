"""`geometric`: the plain geometric finish. Keep descending on the estimated port axis from the handoff,
slow over the last millimetres before the mouth and at the bottom, press gently past the seat and hold
until the insertion event. No lateral correction: it seats when the estimates are inside the capture
range (about 0.3 mm and 1 deg on the SFP cage, which has no chamfer) and stalls on the rim otherwise.
It is the baseline the cable-insertion seed's geometric controller corresponds to.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from insertkit.api import Handoff, Task
from insertkit.geometry_ctrl.actions import delta_action
from insertkit.geometry_ctrl.standoff import DescentProfile, descent_standoffs, standoff_tcp_target


@dataclass(frozen=True)
class GeometricConfig:
    press_depth: float = 0.003  # m past the seat: presses with about K * press_depth
    profile: DescentProfile = DescentProfile(free_speed=0.03, insert_speed=0.012)


class GeometricDescent:
    """Descends on the estimated axis; see the module docstring."""

    name = "geometric"

    def __init__(self, config: GeometricConfig | None = None, **overrides: Any) -> None:
        import dataclasses

        self.config = dataclasses.replace(config or GeometricConfig(), **overrides)
        self._plan: list[float] = []

    def reset(self, task: Task, handoff: Handoff) -> None:
        c, h = self.config, handoff
        self.handoff = h
        self._cmd = np.asarray(h.world_T_tcp, float).copy()
        final = -(h.entrance_depth + c.press_depth)
        self._plan = descent_standoffs(h.standoff, final, h.entrance_depth, h.policy_dt, c.profile)
        self._final = final
        self._k = 0

    def act(self, obs: Mapping[str, Any]) -> np.ndarray:
        h = self.handoff
        s = self._plan[self._k] if self._k < len(self._plan) else self._final
        self._k += 1
        desired = standoff_tcp_target(h.world_T_port, h.tcp_T_tip, h.entrance_depth, s)
        action, self._cmd = delta_action(self._cmd, desired, h.action_scale)
        return action
