"""Privileged-teacher intervention: online success seeding for prior-data RL.

The research's RLPD run never seated online, so the +75 of a seated state lived only in the offline
prior and the critic, correctly, learned that the current actor never gets there. HIL-SERL seeds
success with a human who takes over; here the simulator's ground truth takes over instead. An
intervened episode lets the actor act for `after` steps, then this expert finishes from wherever the
actor left the plug: back to the true axis (lifting to `backoff` before the mouth first when the tip is
off the axis and already at the rim), then the geometric descent on the true axis with the true grasp.
Its actions go into the online buffer as what was executed (and are expressed as actor outputs by the
policy's `Featurizer`), so successful online transitions exist from the first round on.

Training only: it reads the true port pose and grasp. A deployed policy never runs it.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import NDArray

from insertkit.geometry_ctrl.actions import delta_action
from insertkit.geometry_ctrl.standoff import DescentProfile, descent_standoffs, standoff_tcp_target
from insertkit.transforms import Mat4

if TYPE_CHECKING:
    from insertkit.api import SimulatedCell


@dataclass(frozen=True)
class ExpertConfig:
    profile: DescentProfile = DescentProfile(free_speed=0.03, insert_speed=0.010)
    press_depth: float = 0.003  # m past the seat
    backoff: float = 0.002  # m before the mouth to lift to when off the axis at the rim
    lateral_gate: float = 0.0003  # m off the axis that counts as off
    realign_steps: int = 6  # steps held at the back-off standoff while the tip returns to the axis


class PrivilegedExpert:
    """Finishes an insertion from the current state with ground truth (module docstring)."""

    def __init__(self, config: ExpertConfig | None = None) -> None:
        self.config = config or ExpertConfig()
        self.plan: list[float] = []
        self.k = 0

    def start(self, cell: SimulatedCell, policy_dt: float) -> None:
        """Plan from the cell's current true tip pose."""
        c = self.config
        tip = cell.tip_in_port()
        E = cell.entrance_depth()
        standoff = -(float(tip[2, 3]) + E)
        lateral = float(np.hypot(tip[0, 3], tip[1, 3]))
        s0 = standoff
        plan: list[float] = []
        if lateral > c.lateral_gate and standoff < c.backoff:
            s0 = c.backoff
            plan = [s0] * c.realign_steps
        final = -(E + c.press_depth)
        plan += descent_standoffs(max(s0, final + 1e-6), final, E, policy_dt, c.profile)
        self.plan, self.k = plan or [final], 0

    def act(
        self, cell: SimulatedCell, world_T_cmd: Mat4, action_scale: tuple[float, float]
    ) -> NDArray[np.float64]:
        """The env action toward the next planned standoff on the true axis."""
        s = self.plan[min(self.k, len(self.plan) - 1)]
        self.k += 1
        desired = standoff_tcp_target(cell.port().world_T_port, cell.tcp_T_tip_true, cell.entrance_depth(), s)
        action, _ = delta_action(world_T_cmd, desired, action_scale)
        return action


__all__ = ["ExpertConfig", "PrivilegedExpert"]
