"""Numeric limits of a trial: board pose ranges, nominal grasp and its tolerances, NIC yaw, and the rail
translation limits (:class:`RailLimits`, :class:`BoardLimits`, the three disagreeing sets, the
generator's set and what the parser accepts; see :mod:`insertkit.board.config` for why they disagree).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Final

from .names import RailKind, rail_kind

__all__ = [
    "BOARD_PITCH",
    "BOARD_POSE_ACCEPTED",
    "BOARD_ROLL",
    "BOARD_X_RANGE",
    "BOARD_YAW_RANGE",
    "BOARD_Y_RANGE",
    "BOARD_Z",
    "DOCUMENTED_LIMITS",
    "ENGINE_FALLBACK_LIMITS",
    "ENGINE_SAMPLE_LIMITS",
    "GENERATOR_LIMITS",
    "GRIPPER_OFFSET_TOLERANCE",
    "GRIPPER_RPY_TOLERANCE",
    "NIC_YAW_LIMIT",
    "NOMINAL_CABLE_RPY",
    "NOMINAL_GRIPPER_OFFSET",
    "BoardLimits",
    "RailLimits",
    "accepted_limits",
]

# ----------------------------------------------------------------------------------------------------
# Numeric limits
# ----------------------------------------------------------------------------------------------------
#: NIC card yaw on its rail, +-10 deg (eval randomization range), rad.
NIC_YAW_LIMIT: Final[float] = math.radians(10.0)

# Board pose ranges used by the random generator (world frame, m / rad), around the sample values
# (0.15, -0.2, yaw 3.1415) and (0.17, 0.0, yaw 3.0). Eval varies x, y and yaw only.
BOARD_X_RANGE: Final[tuple[float, float]] = (0.13, 0.19)
BOARD_Y_RANGE: Final[tuple[float, float]] = (-0.22, 0.02)
BOARD_YAW_RANGE: Final[tuple[float, float]] = (2.9, 3.3)
BOARD_Z: Final[float] = 1.14
BOARD_ROLL: Final[float] = 0.0
BOARD_PITCH: Final[float] = 0.0
#: Board pose a trial config may give (m / rad): the board lies flat on the table, within 0.1 m of the
#: eval's x / y range (a board further out is not where the cell's arm and cameras work: x = 50 m was
#: accepted before), z within 5 cm of the table, roll and pitch within 0.1 rad, any yaw in [-2 pi, 2 pi].
BOARD_POSE_ACCEPTED: Final[dict[str, tuple[float, float]]] = {
    "x": (BOARD_X_RANGE[0] - 0.1, BOARD_X_RANGE[1] + 0.1),
    "y": (BOARD_Y_RANGE[0] - 0.1, BOARD_Y_RANGE[1] + 0.1),
    "z": (BOARD_Z - 0.05, BOARD_Z + 0.05),
    "roll": (-0.1, 0.1),
    "pitch": (-0.1, 0.1),
    "yaw": (-2 * math.pi, 2 * math.pi),
}

#: Nominal cable spawn offset from the TCP (world frame, unrotated), m, per plug type held in the gripper.
NOMINAL_GRIPPER_OFFSET: Final[dict[str, tuple[float, float, float]]] = {
    "sfp": (0.0, 0.015385, 0.04245),
    "sc": (0.0, 0.015385, 0.04045),
}
#: Nominal absolute world roll, pitch, yaw of the spawned cable, rad (same for both plug types).
NOMINAL_CABLE_RPY: Final[tuple[float, float, float]] = (0.4432, -0.4838, 1.3303)
#: Max per-component deviation of ``gripper_offset`` from nominal, m. Further would put the plug inside the
#: gripper fingers or push it into the board. (Sample trial 2 uses z +3 mm from nominal.)
GRIPPER_OFFSET_TOLERANCE: Final[float] = 0.010
#: Max deviation of each cable roll/pitch/yaw from nominal, rad.
GRIPPER_RPY_TOLERANCE: Final[float] = 0.2

_TOL: Final[float] = 1e-12  # float slack on range checks


# ----------------------------------------------------------------------------------------------------
# Rail limits
# ----------------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class RailLimits:
    """Closed translation interval along one rail kind, metres from the rail centre."""

    min_translation: float
    max_translation: float

    def __post_init__(self) -> None:
        object.__setattr__(self, "min_translation", float(self.min_translation))
        object.__setattr__(self, "max_translation", float(self.max_translation))
        if not self.min_translation <= self.max_translation:
            raise ValueError(
                f"RailLimits: min_translation {self.min_translation} > max {self.max_translation}"
            )

    def contains(self, translation: float) -> bool:
        return self.min_translation - _TOL <= translation <= self.max_translation + _TOL

    def clamp(self, translation: float) -> float:
        return float(min(max(translation, self.min_translation), self.max_translation))

    def hull(self, other: RailLimits) -> RailLimits:
        return RailLimits(
            min(self.min_translation, other.min_translation), max(self.max_translation, other.max_translation)
        )


@dataclass(frozen=True)
class BoardLimits:
    """Translation limits for the three rail kinds (the file's ``task_board_limits``)."""

    nic_rail: RailLimits
    sc_rail: RailLimits
    mount_rail: RailLimits

    def for_kind(self, kind: RailKind) -> RailLimits:
        return {"nic": self.nic_rail, "sc": self.sc_rail, "mount": self.mount_rail}[kind]

    def for_rail(self, rail_name: str) -> RailLimits:
        return self.for_kind(rail_kind(rail_name))

    def hull(self, other: BoardLimits) -> BoardLimits:
        return BoardLimits(
            self.nic_rail.hull(other.nic_rail),
            self.sc_rail.hull(other.sc_rail),
            self.mount_rail.hull(other.mount_rail),
        )

    @classmethod
    def engine_sample(cls) -> BoardLimits:
        """:data:`ENGINE_SAMPLE_LIMITS`."""
        return ENGINE_SAMPLE_LIMITS

    @classmethod
    def engine_fallback(cls) -> BoardLimits:
        """:data:`ENGINE_FALLBACK_LIMITS`."""
        return ENGINE_FALLBACK_LIMITS

    @classmethod
    def documented(cls) -> BoardLimits:
        """:data:`DOCUMENTED_LIMITS`."""
        return DOCUMENTED_LIMITS


#: ``task_board_limits`` of the engine's ``sample_config.yaml``: nic [-0.0215, 0.0234], sc [-0.06, 0.055],
#: mount +-0.09425 m: the set the engine's own config declares (what it is meant to clamp to). Its SC minimum
#: (-0.06) is 5 mm below the fallback's (-0.055); the engine as coded (it applies the fallback, see
#: :mod:`insertkit.board.config`) would clamp an SC translation in [-0.06, -0.055) to -0.055, which is why
#: the generator defaults to :data:`GENERATOR_LIMITS` instead.
ENGINE_SAMPLE_LIMITS: Final[BoardLimits] = BoardLimits(
    nic_rail=RailLimits(-0.0215, 0.0234),
    sc_rail=RailLimits(-0.06, 0.055),
    mount_rail=RailLimits(-0.09425, 0.09425),
)
#: The defaults hard-coded in ``aic_engine`` ``spawn_entity`` (also the xacro comment for NIC):
#: nic [-0.048, 0.036], sc +-0.055, mount +-0.09625 m. With the engine's own file layout these are the limits
#: the engine really clamps to.
ENGINE_FALLBACK_LIMITS: Final[BoardLimits] = BoardLimits(
    nic_rail=RailLimits(-0.048, 0.036),
    sc_rail=RailLimits(-0.055, 0.055),
    mount_rail=RailLimits(-0.09625, 0.09625),
)
#: ``docs/task_board_description.md``: nic [0, 0.062], sc [0, 0.115], fixtures [0, 0.188] m. Not used by the
#: engine; kept for reference.
DOCUMENTED_LIMITS: Final[BoardLimits] = BoardLimits(
    nic_rail=RailLimits(0.0, 0.062),
    sc_rail=RailLimits(0.0, 0.115),
    mount_rail=RailLimits(0.0, 0.188),
)


#: The random-trial generator's default: the overlap of the sample config's set and the engine's fallback
#: (nic [-0.0215, 0.0234], sc +-0.055, mount +-0.09425 m). Every generated translation is one the sample
#: declares and one the engine's clamp leaves alone, whichever set the engine ends up applying.
GENERATOR_LIMITS: Final[BoardLimits] = BoardLimits(
    nic_rail=RailLimits(-0.0215, 0.0234),
    sc_rail=RailLimits(-0.055, 0.055),
    mount_rail=RailLimits(-0.09425, 0.09425),
)


def accepted_limits(file_limits: BoardLimits) -> BoardLimits:
    """Translation ranges the (non-strict) parser accepts: the hull of the file's own ``task_board_limits``
    and :data:`ENGINE_FALLBACK_LIMITS` (what the engine really clamps to, see
    :mod:`insertkit.board.config`)."""
    return file_limits.hull(ENGINE_FALLBACK_LIMITS)
