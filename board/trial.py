"""The frozen dataclasses a trial config parses into (SI units): :class:`Pose6`, :class:`RailEntity`,
:class:`BoardConfig`, :class:`CableConfig`, :class:`Task`, :class:`Trial`, :class:`TrialSet`.
(:class:`Task` is defined in :mod:`insertkit.api`, the policy API, and re-exported here.)
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

# Task is defined by the policy API (a last-mile policy's `reset` receives it, and a plugin must not need
# the board package); it is re-exported here, where the trial config parses into it.
from insertkit.api import Task
from insertkit.transforms import make_T, rpy_to_rot

from .exceptions import UnknownNameError
from .limits import ENGINE_FALLBACK_LIMITS, BoardLimits
from .names import (
    _MODULE_RAIL,
    _PLUG_FOR_CABLE_TYPE,
    _RAIL_MODULE,
    ALL_MODULES,
    HOME_JOINT_NAMES,
    HOME_JOINT_POSITIONS,
)

__all__ = ["BoardConfig", "CableConfig", "Pose6", "RailEntity", "Task", "Trial", "TrialSet"]


@dataclass(frozen=True)
class Pose6:
    """Position (m) and ROS roll/pitch/yaw (rad)."""

    x: float
    y: float
    z: float
    roll: float
    pitch: float
    yaw: float

    def __post_init__(self) -> None:
        for name in ("x", "y", "z", "roll", "pitch", "yaw"):
            object.__setattr__(self, name, float(getattr(self, name)))

    def to_matrix(self) -> np.ndarray:
        """4x4 float64 homogeneous transform; rotation = Rz(yaw) @ Ry(pitch) @ Rx(roll) (ROS rpy)."""
        return make_T(rpy_to_rot(self.roll, self.pitch, self.yaw), (self.x, self.y, self.z)).astype(
            np.float64
        )


@dataclass(frozen=True)
class RailEntity:
    """What sits on one rail. ``translation`` is metres from the rail centre; rpy in radians.

    An absent rail is ``RailEntity(False, None, 0, 0, 0, 0)`` (:meth:`absent`); its pose is meaningless.
    ``name`` is the file's ``entity_name``: kept for write-back, ignored for naming (as the engine does).
    """

    present: bool
    name: str | None
    translation: float
    roll: float
    pitch: float
    yaw: float

    def __post_init__(self) -> None:
        object.__setattr__(self, "present", bool(self.present))
        for name in ("translation", "roll", "pitch", "yaw"):
            object.__setattr__(self, name, float(getattr(self, name)))

    @classmethod
    def absent(cls) -> RailEntity:
        return cls(False, None, 0.0, 0.0, 0.0, 0.0)


@dataclass(frozen=True)
class BoardConfig:
    """Task board pose in the world and the entity on every rail (``rails`` in file order, all 13 rails)."""

    pose: Pose6
    rails: Mapping[str, RailEntity]

    def __post_init__(self) -> None:
        object.__setattr__(self, "rails", dict(self.rails))

    def present_modules(self) -> list[str]:
        """Target modules (``nic_card_mount_<i>``, ``sc_port_<i>``) that are present, in rail order."""
        return [
            _RAIL_MODULE[rail] for rail, ent in self.rails.items() if ent.present and rail in _RAIL_MODULE
        ]

    def module_rail(self, module_name: str) -> str:
        """Rail that holds ``module_name`` (whether or not it is present)."""
        if module_name not in _MODULE_RAIL:
            raise UnknownNameError("module_name", module_name, ALL_MODULES)
        return _MODULE_RAIL[module_name]

    def clamped(self, limits: BoardLimits = ENGINE_FALLBACK_LIMITS) -> BoardConfig:
        """The board with every present translation clamped into ``limits``, as ``aic_engine`` does before
        spawning. The default is what the engine applies with its own file layout
        (:mod:`insertkit.board.config`)."""
        rails = {
            r: (
                RailEntity(e.present, e.name, limits.for_rail(r).clamp(e.translation), e.roll, e.pitch, e.yaw)
                if e.present
                else e
            )
            for r, e in self.rails.items()
        }
        return BoardConfig(self.pose, rails)


@dataclass(frozen=True)
class CableConfig:
    """One cable. ``gripper_offset_xyz`` is added to the TCP world position (world frame, unrotated, m);
    ``roll``/``pitch``/``yaw`` are the cable model's absolute world orientation (rad)."""

    name: str
    gripper_offset_xyz: tuple[float, float, float]
    roll: float
    pitch: float
    yaw: float
    attach_cable_to_gripper: bool
    cable_type: str

    def __post_init__(self) -> None:
        xyz = tuple(float(v) for v in self.gripper_offset_xyz)
        if len(xyz) != 3:
            raise ValueError(f"CableConfig.gripper_offset_xyz needs 3 values, got {len(xyz)}")
        object.__setattr__(self, "gripper_offset_xyz", xyz)
        for name in ("roll", "pitch", "yaw"):
            object.__setattr__(self, name, float(getattr(self, name)))
        object.__setattr__(self, "attach_cable_to_gripper", bool(self.attach_cable_to_gripper))

    @property
    def gripper_plug_type(self) -> str | None:
        """Plug type at the gripper end (``"sfp"`` for ``sfp_sc_cable``, ``"sc"`` for the reversed one)."""
        return _PLUG_FOR_CABLE_TYPE.get(self.cable_type)


@dataclass(frozen=True)
class Trial:
    """One trial: the board, the cables (in file order) and the tasks (only the first is scored)."""

    name: str
    board: BoardConfig
    cables: Mapping[str, CableConfig]
    tasks: tuple[Task, ...]

    def __post_init__(self) -> None:
        object.__setattr__(self, "cables", dict(self.cables))
        object.__setattr__(self, "tasks", tuple(self.tasks))
        if not self.tasks:
            raise ValueError(f"Trial {self.name!r} has no tasks")

    @property
    def task(self) -> Task:
        """The first task: the engine's scorer handles only the first connection."""
        return self.tasks[0]

    @property
    def cable(self) -> CableConfig:
        """The cable the first task names."""
        return self.cables[self.task.cable_name]


@dataclass(frozen=True)
class TrialSet:
    """A whole engine config. ``limits`` is the file's ``task_board_limits``; ``home_joint_positions`` are
    rad in :data:`HOME_JOINT_NAMES` order; ``extra`` holds every other top-level key (e.g. ``scoring``)
    verbatim for write-back."""

    limits: BoardLimits
    trials: tuple[Trial, ...]
    home_joint_positions: tuple[float, ...] = HOME_JOINT_POSITIONS
    extra: Mapping[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        object.__setattr__(self, "trials", tuple(self.trials))
        home = tuple(float(v) for v in self.home_joint_positions)
        if len(home) != len(HOME_JOINT_NAMES):
            raise ValueError(f"TrialSet.home_joint_positions needs 6 values, got {len(home)}")
        object.__setattr__(self, "home_joint_positions", home)
        object.__setattr__(self, "extra", dict(self.extra))
        names = [t.name for t in self.trials]
        if len(set(names)) != len(names):
            raise ValueError(f"TrialSet has duplicate trial names: {names}")

    def trial(self, name: str) -> Trial:
        for t in self.trials:
            if t.name == name:
                return t
        raise UnknownNameError("trials", name, [t.name for t in self.trials])
