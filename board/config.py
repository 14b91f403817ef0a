"""The AIC task board's trial configuration as data: read, validate and write the engine's trial YAML.

The file format is the one ``aic_engine`` reads (``aic_engine/config/sample_config.yaml``; a verbatim copy is
``datasets/aic_sample_config.yaml``). :func:`load_trials` / :func:`parse_trials` turn it into frozen
dataclasses in SI units (metres, radians, seconds), :func:`dump_trials` / :func:`save_trials` write the same
shape back, and :func:`random_trial` / :func:`random_trial_set` draw seeded random trials inside a
:class:`BoardLimits`.

Naming follows the engine, not the file: NIC rail ``i`` holds module ``nic_card_mount_<i>`` (ports
``sfp_port_0``/``sfp_port_1``) and SC rail ``i`` holds ``sc_port_<i>`` (port ``sc_port_base``), whatever the
rail's ``entity_name`` says (that name is kept only so it can be written back).

Rail translation limits. Three sets disagree (reference fact sheet sections 1 and 9.2):

* :data:`ENGINE_SAMPLE_LIMITS` -- the ``task_board_limits`` block of the engine's sample config.
* :data:`ENGINE_FALLBACK_LIMITS` -- the defaults hard-coded in ``Engine::spawn_entity``.
* :data:`DOCUMENTED_LIMITS` -- ``docs/task_board_description.md`` (apparently measured from a rail end, not
  the rail centre the engine uses; the engine never reads them).

Which one the engine applies: in the ``aic_engine.cpp`` versions read for this module, ``spawn_entity`` looks
``task_board_limits`` up under the *trial* node (``trial.config``), while the sample file has it at the top
level, so with the engine's own file the clamp actually uses the fallback set. That is why the sample's NIC
translation 0.036 m (exactly the fallback maximum) is outside the file's own NIC limits [-0.0215, 0.0234] m.
The parser therefore accepts a translation when it is inside the file's own limits *or* inside the range the
engine really clamps to (the hull of the two, see :func:`accepted_limits`); anything outside both is an
:class:`~insertkit.board.exceptions.OutOfRangeError`. Pass ``strict_limits=True`` to check against the file's
own limits only (the unmodified sample then fails). :meth:`BoardConfig.clamped` gives the board the engine
would build.
"""

from __future__ import annotations

import contextlib
import copy
import io
import math
import os
import tempfile
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Final, Literal

import numpy as np
import yaml

from insertkit.transforms import make_T, rpy_to_rot

from .exceptions import (
    ConfigSyntaxError,
    ConfigTypeError,
    InconsistentTaskError,
    MissingFieldError,
    OutOfRangeError,
    UnknownNameError,
)

__all__ = [
    "ALL_MODULES",
    "ALL_RAILS",
    "BOARD_PITCH",
    "BOARD_ROLL",
    "BOARD_X_RANGE",
    "BOARD_YAW_RANGE",
    "BOARD_Y_RANGE",
    "BOARD_Z",
    "CABLE_TYPES",
    "CABLE_TYPE_FOR_PLUG",
    "DOCUMENTED_LIMITS",
    "ENGINE_FALLBACK_LIMITS",
    "ENGINE_SAMPLE_LIMITS",
    "GRIPPER_OFFSET_TOLERANCE",
    "GRIPPER_RPY_TOLERANCE",
    "HOME_JOINT_NAMES",
    "HOME_JOINT_POSITIONS",
    "MODULE_PORTS",
    "MOUNT_RAILS",
    "NIC_PORTS",
    "NIC_RAILS",
    "NIC_YAW_LIMIT",
    "NOMINAL_CABLE_RPY",
    "NOMINAL_GRIPPER_OFFSET",
    "PLUG_NAMES",
    "PLUG_TYPES",
    "SC_PORTS",
    "SC_RAILS",
    "TASK_CABLE_TYPES",
    "BoardConfig",
    "BoardLimits",
    "CableConfig",
    "Pose6",
    "RailEntity",
    "RailLimits",
    "Task",
    "Trial",
    "TrialSet",
    "accepted_limits",
    "dump_trials",
    "engine_scoring_section",
    "load_trials",
    "module_for_rail",
    "parse_trials",
    "rail_kind",
    "random_trial",
    "random_trial_set",
    "save_trials",
]

PlugType = Literal["sfp", "sc"]
RailKind = Literal["nic", "sc", "mount"]

# ----------------------------------------------------------------------------------------------------
# Names
# ----------------------------------------------------------------------------------------------------
NIC_RAILS: Final[tuple[str, ...]] = tuple(f"nic_rail_{i}" for i in range(5))
SC_RAILS: Final[tuple[str, ...]] = ("sc_rail_0", "sc_rail_1")
MOUNT_RAILS: Final[tuple[str, ...]] = (
    "lc_mount_rail_0",
    "sfp_mount_rail_0",
    "sc_mount_rail_0",
    "lc_mount_rail_1",
    "sfp_mount_rail_1",
    "sc_mount_rail_1",
)
ALL_RAILS: Final[tuple[str, ...]] = NIC_RAILS + SC_RAILS + MOUNT_RAILS

NIC_PORTS: Final[tuple[str, ...]] = ("sfp_port_0", "sfp_port_1")
SC_PORTS: Final[tuple[str, ...]] = ("sc_port_base",)
_RAIL_MODULE: Final[dict[str, str]] = {
    **{rail: f"nic_card_mount_{i}" for i, rail in enumerate(NIC_RAILS)},
    **{rail: f"sc_port_{i}" for i, rail in enumerate(SC_RAILS)},
}
_MODULE_RAIL: Final[dict[str, str]] = {m: r for r, m in _RAIL_MODULE.items()}
ALL_MODULES: Final[tuple[str, ...]] = tuple(_RAIL_MODULE.values())
#: Target module -> its port names.
MODULE_PORTS: Final[dict[str, tuple[str, ...]]] = {
    m: (NIC_PORTS if r in NIC_RAILS else SC_PORTS) for r, m in _RAIL_MODULE.items()
}
_MODULE_PLUG: Final[dict[str, str]] = {
    m: ("sfp" if r in NIC_RAILS else "sc") for r, m in _RAIL_MODULE.items()
}

PLUG_TYPES: Final[tuple[str, ...]] = ("sfp", "sc")
#: Plug type -> the plug frame the scorer checks (``<cable>/<plug_name>_link``).
PLUG_NAMES: Final[dict[str, str]] = {"sfp": "sfp_tip", "sc": "sc_tip"}
CABLE_TYPES: Final[tuple[str, ...]] = ("sfp_sc_cable", "sfp_sc_cable_reversed")
#: ``sfp_sc_cable`` has the SFP end at the gripper; the ``_reversed`` variant has the SC end there.
CABLE_TYPE_FOR_PLUG: Final[dict[str, str]] = {"sfp": "sfp_sc_cable", "sc": "sfp_sc_cable_reversed"}
_PLUG_FOR_CABLE_TYPE: Final[dict[str, str]] = {c: p for p, c in CABLE_TYPE_FOR_PLUG.items()}
#: Values of the *task's* ``cable_type`` field (not the scene cable's).
TASK_CABLE_TYPES: Final[tuple[str, ...]] = ("sfp_sc",)

HOME_JOINT_NAMES: Final[tuple[str, ...]] = (
    "shoulder_pan_joint",
    "shoulder_lift_joint",
    "elbow_joint",
    "wrist_1_joint",
    "wrist_2_joint",
    "wrist_3_joint",
)
#: The engine sample's home pose, rad, in :data:`HOME_JOINT_NAMES` order.
HOME_JOINT_POSITIONS: Final[tuple[float, ...]] = (-0.1597, -1.3542, -1.6648, -1.6933, 1.5710, 1.4110)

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
# Limits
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
#: mount +-0.09425 m. This is the generator's default: it is the limit set the engine's own config declares
#: (what the engine is meant to clamp to), and it is the narrowest, safest set for the NIC rail -- its NIC and
#: mount ranges lie inside the fallback ranges, so a generated NIC card or mount is never moved by the
#: engine's clamp whichever set the engine ends up applying. Caveat: its SC minimum (-0.06) is 5 mm below the
#: fallback's (-0.055); the engine as coded (it applies the fallback, see the module docstring) would clamp an
#: SC translation in [-0.06, -0.055) to -0.055.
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
    and :data:`ENGINE_FALLBACK_LIMITS` (what the engine really clamps to, see the module docstring)."""
    return file_limits.hull(ENGINE_FALLBACK_LIMITS)


def rail_kind(rail_name: str) -> RailKind:
    """``"nic"``, ``"sc"`` or ``"mount"``; :class:`UnknownNameError` for any other name."""
    if rail_name in NIC_RAILS:
        return "nic"
    if rail_name in SC_RAILS:
        return "sc"
    if rail_name in MOUNT_RAILS:
        return "mount"
    raise UnknownNameError("rail_name", rail_name, ALL_RAILS)


def module_for_rail(rail_name: str) -> str | None:
    """Target module on a rail (``nic_card_mount_<i>`` / ``sc_port_<i>``); ``None`` for pick (mount) rails."""
    rail_kind(rail_name)
    return _RAIL_MODULE.get(rail_name)


# ----------------------------------------------------------------------------------------------------
# Data classes
# ----------------------------------------------------------------------------------------------------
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
        spawning. The default is what the engine applies with its own file layout (module docstring)."""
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
class Task:
    """One ``aic_task_interfaces/Task`` goal (``name`` is the message ``id``); ``time_limit`` in seconds."""

    name: str
    cable_type: str
    cable_name: str
    plug_type: str
    plug_name: str
    port_type: str
    port_name: str
    target_module_name: str
    time_limit: float

    def __post_init__(self) -> None:
        object.__setattr__(self, "time_limit", float(self.time_limit))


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


# ----------------------------------------------------------------------------------------------------
# Parsing
# ----------------------------------------------------------------------------------------------------
_SafeLoaderBase: Any = getattr(yaml, "CSafeLoader", yaml.SafeLoader)  # libyaml when available (faster)
_SafeDumperBase: Any = getattr(yaml, "CSafeDumper", yaml.SafeDumper)


class _Loader(_SafeLoaderBase):
    """Safe loader that refuses duplicate mapping keys (PyYAML silently keeps the last one)."""


def _construct_mapping(loader: _Loader, node: yaml.MappingNode, deep: bool = False) -> dict[Any, Any]:
    loader.flatten_mapping(node)
    seen: dict[Any, Any] = {}
    for key_node, _ in node.value:
        key = loader.construct_object(key_node, deep=deep)
        if key in seen:
            raise yaml.constructor.ConstructorError(
                "while constructing a mapping",
                node.start_mark,
                f"found duplicate key {key!r}",
                key_node.start_mark,
            )
        seen[key] = None
    return loader.construct_mapping(node, deep=deep)


_Loader.add_constructor(yaml.resolver.BaseResolver.DEFAULT_MAPPING_TAG, _construct_mapping)


def _join(path: str, key: object) -> str:
    return f"{path}.{key}" if path else str(key)


class _Parser:
    def __init__(self, source: str, strict_limits: bool) -> None:
        self.source = source
        self.strict_limits = strict_limits

    # -- primitives ----------------------------------------------------------------------------------------
    def mapping(self, value: Any, path: str, what: str) -> dict[Any, Any]:
        if not isinstance(value, dict):
            raise ConfigTypeError(path, value, f"a mapping ({what})", source=self.source)
        return value

    def keys(self, node: Mapping[Any, Any], allowed: Iterable[str], path: str) -> None:
        allowed = tuple(allowed)
        for key in node:
            if key not in allowed:
                raise UnknownNameError(_join(path, key), key, allowed, source=self.source)

    def get(self, node: Mapping[Any, Any], key: str, path: str, expected: str) -> Any:
        if key not in node:
            raise MissingFieldError(_join(path, key), expected, source=self.source)
        return node[key]

    def number(self, node: Mapping[Any, Any], key: str, path: str, unit: str) -> float:
        value = self.get(node, key, path, f"a number in {unit}")
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
            raise ConfigTypeError(_join(path, key), value, f"a finite number in {unit}", source=self.source)
        return float(value)

    def boolean(self, node: Mapping[Any, Any], key: str, path: str) -> bool:
        value = self.get(node, key, path, "True or False")
        if not isinstance(value, bool):
            raise ConfigTypeError(_join(path, key), value, "True or False", source=self.source)
        return value

    def string(self, node: Mapping[Any, Any], key: str, path: str) -> str:
        value = self.get(node, key, path, "a string")
        if not isinstance(value, str):
            raise ConfigTypeError(_join(path, key), value, "a string", source=self.source)
        return value

    def name(self, node: Mapping[Any, Any], key: str, path: str, allowed: Iterable[str]) -> str:
        allowed = tuple(allowed)
        value = self.get(node, key, path, "one of " + ", ".join(allowed))
        if value not in allowed:
            raise UnknownNameError(_join(path, key), value, allowed, source=self.source)
        return str(value)

    def in_range(self, value: float, path: str, low: float, high: float, unit: str, note: str = "") -> None:
        if not low - _TOL <= value <= high + _TOL:
            raise OutOfRangeError(path, value, low, high, unit, note=note, source=self.source)

    # -- document ------------------------------------------------------------------------------------------
    def document(self, root: Any) -> TrialSet:
        root = self.mapping(root, "(document)", "top level with trials, robot, task_board_limits, scoring")
        limits = self.limits(
            self.get(root, "task_board_limits", "", "nic_rail, sc_rail and mount_rail limits")
        )
        home = self.robot(self.get(root, "robot", "", "a mapping with home_joint_positions"))
        trials_node = self.mapping(
            self.get(root, "trials", "", "a mapping of trial name -> trial"), "trials", "trial name -> trial"
        )
        if not trials_node:
            raise MissingFieldError("trials.<trial_name>", "at least one trial", source=self.source)
        trials = tuple(self.trial(str(name), node, limits) for name, node in trials_node.items())
        extra = {
            str(k): copy.deepcopy(v)
            for k, v in root.items()
            if k not in ("task_board_limits", "robot", "trials")
        }
        return TrialSet(limits=limits, trials=trials, home_joint_positions=home, extra=extra)

    def limits(self, node: Any) -> BoardLimits:
        path = "task_board_limits"
        node = self.mapping(node, path, "nic_rail, sc_rail, mount_rail")
        kinds = ("nic_rail", "sc_rail", "mount_rail")
        self.keys(node, kinds, path)
        out = {}
        for kind in kinds:
            kpath = _join(path, kind)
            knode = self.mapping(self.get(node, kind, path, "min_translation and max_translation"), kpath, "")
            self.keys(knode, ("min_translation", "max_translation"), kpath)
            lo = self.number(knode, "min_translation", kpath, "m")
            hi = self.number(knode, "max_translation", kpath, "m")
            self.in_range(
                hi, _join(kpath, "max_translation"), lo, math.inf, "m", "max must be >= min_translation"
            )
            out[kind] = RailLimits(lo, hi)
        return BoardLimits(**out)

    def robot(self, node: Any) -> tuple[float, ...]:
        node = self.mapping(node, "robot", "home_joint_positions")
        self.keys(node, ("home_joint_positions",), "robot")
        path = "robot.home_joint_positions"
        joints = self.mapping(
            self.get(node, "home_joint_positions", "robot", "joint name -> position (rad)"),
            path,
            "joint -> rad",
        )
        self.keys(joints, HOME_JOINT_NAMES, path)
        # Stored (and written back) in HOME_JOINT_NAMES order whatever the file order.
        return tuple(self.number(joints, j, path, "rad") for j in HOME_JOINT_NAMES)

    # -- trial ---------------------------------------------------------------------------------------------
    def trial(self, name: str, node: Any, file_limits: BoardLimits) -> Trial:
        path = _join("trials", name)
        node = self.mapping(node, path, "scene and tasks")
        self.keys(node, ("scene", "tasks"), path)
        spath = _join(path, "scene")
        scene = self.mapping(
            self.get(node, "scene", path, "task_board and cables"), spath, "task_board, cables"
        )
        self.keys(scene, ("task_board", "cables"), spath)
        board = self.board(
            self.get(scene, "task_board", spath, "pose and rails"), _join(spath, "task_board"), file_limits
        )
        cables = self.cables(self.get(scene, "cables", spath, "cable name -> cable"), _join(spath, "cables"))
        tasks = self.tasks(
            self.get(node, "tasks", path, "task name -> task"), _join(path, "tasks"), board, cables
        )
        self.grasps(tasks, cables, _join(spath, "cables"))
        return Trial(name=name, board=board, cables=cables, tasks=tasks)

    def board(self, node: Any, path: str, file_limits: BoardLimits) -> BoardConfig:
        node = self.mapping(node, path, "pose and rails")
        self.keys(node, ("pose", *ALL_RAILS), path)
        ppath = _join(path, "pose")
        pnode = self.mapping(self.get(node, "pose", path, "x, y, z, roll, pitch, yaw"), ppath, "x..yaw")
        keys = ("x", "y", "z", "roll", "pitch", "yaw")
        self.keys(pnode, keys, ppath)
        pose = Pose6(
            *(self.number(pnode, k, ppath, "rad" if k in ("roll", "pitch", "yaw") else "m") for k in keys)
        )

        missing = [r for r in (*NIC_RAILS, *SC_RAILS) if r not in node]
        if missing:
            raise MissingFieldError(
                _join(path, missing[0]),
                "entity_present (the engine needs every NIC and SC rail)",
                source=self.source,
            )
        check = file_limits if self.strict_limits else accepted_limits(file_limits)
        rails: dict[str, RailEntity] = {}
        for rail in (k for k in node if k != "pose"):  # file order
            rails[rail] = self.rail(node[rail], _join(path, rail), rail, file_limits, check)
        for rail in MOUNT_RAILS:  # optional for the engine: a missing mount rail is absent
            rails.setdefault(rail, RailEntity.absent())
        return BoardConfig(pose=pose, rails=rails)

    def rail(
        self, node: Any, path: str, rail: str, file_limits: BoardLimits, check: BoardLimits
    ) -> RailEntity:
        node = self.mapping(node, path, "entity_present, entity_name, entity_pose")
        self.keys(node, ("entity_present", "entity_name", "entity_pose"), path)
        if not self.boolean(node, "entity_present", path):
            return RailEntity.absent()  # the engine ignores name and pose of an absent rail
        ename = self.string(node, "entity_name", path)
        epath = _join(path, "entity_pose")
        pose = self.mapping(
            self.get(node, "entity_pose", path, "translation, roll, pitch, yaw"), epath, "pose"
        )
        keys = ("translation", "roll", "pitch", "yaw")
        self.keys(pose, keys, epath)
        t, roll, pitch, yaw = (
            self.number(pose, k, epath, "m" if k == "translation" else "rad") for k in keys
        )
        kind = rail_kind(rail)
        lim = check.for_kind(kind)
        own = file_limits.for_kind(kind)
        if self.strict_limits:
            note = f"the file's task_board_limits.{kind}_rail (strict_limits=True)"
        else:
            fb = ENGINE_FALLBACK_LIMITS.for_kind(kind)
            note = (
                f"the hull of the file's task_board_limits.{kind}_rail [{own.min_translation:.6g}, "
                f"{own.max_translation:.6g}] m and the engine's built-in clamp [{fb.min_translation:.6g}, "
                f"{fb.max_translation:.6g}] m"
            )
        self.in_range(t, _join(epath, "translation"), lim.min_translation, lim.max_translation, "m", note)
        if kind == "nic":
            self.in_range(
                yaw, _join(epath, "yaw"), -NIC_YAW_LIMIT, NIC_YAW_LIMIT, "rad", "NIC card yaw is +-10 deg"
            )
        return RailEntity(True, ename, t, roll, pitch, yaw)

    def cables(self, node: Any, path: str) -> dict[str, CableConfig]:
        node = self.mapping(node, path, "cable name -> cable")
        out: dict[str, CableConfig] = {}
        attached: str | None = None
        for cname, cnode in node.items():
            cname = str(cname)
            cpath = _join(path, cname)
            cnode = self.mapping(cnode, cpath, "pose, attach_cable_to_gripper, cable_type")
            self.keys(cnode, ("pose", "attach_cable_to_gripper", "cable_type"), cpath)
            ppath = _join(cpath, "pose")
            pnode = self.mapping(
                self.get(cnode, "pose", cpath, "gripper_offset, roll, pitch, yaw"), ppath, ""
            )
            self.keys(pnode, ("gripper_offset", "roll", "pitch", "yaw"), ppath)
            opath = _join(ppath, "gripper_offset")
            onode = self.mapping(self.get(pnode, "gripper_offset", ppath, "x, y, z in m"), opath, "x, y, z")
            self.keys(onode, ("x", "y", "z"), opath)
            ox, oy, oz = (self.number(onode, k, opath, "m") for k in ("x", "y", "z"))
            roll, pitch, yaw = (self.number(pnode, k, ppath, "rad") for k in ("roll", "pitch", "yaw"))
            attach = self.boolean(cnode, "attach_cable_to_gripper", cpath)
            ctype = self.name(cnode, "cable_type", cpath, CABLE_TYPES)
            if attach and attached is not None:
                raise InconsistentTaskError(
                    _join(cpath, "attach_cable_to_gripper"),
                    attach,
                    f"cable {attached!r} is already attached to the gripper; the engine allows only one",
                    source=self.source,
                )
            if attach:
                attached = cname
            out[cname] = CableConfig(cname, (ox, oy, oz), roll, pitch, yaw, attach, ctype)
        return out

    def tasks(
        self, node: Any, path: str, board: BoardConfig, cables: Mapping[str, CableConfig]
    ) -> tuple[Task, ...]:
        node = self.mapping(node, path, "task name -> task")
        if not node:
            raise MissingFieldError(_join(path, "<task_name>"), "at least one task", source=self.source)
        fields = (
            "cable_type",
            "cable_name",
            "plug_type",
            "plug_name",
            "port_type",
            "port_name",
            "target_module_name",
            "time_limit",
        )
        present = board.present_modules()
        out = []
        for tname, tnode in node.items():
            tname = str(tname)
            tpath = _join(path, tname)
            tnode = self.mapping(tnode, tpath, ", ".join(fields))
            self.keys(tnode, fields, tpath)
            for f in fields:  # report a missing field before judging the others
                self.get(tnode, f, tpath, "a value")
            cable_type = self.name(tnode, "cable_type", tpath, TASK_CABLE_TYPES)
            cable_name = self.name(tnode, "cable_name", tpath, tuple(cables))
            plug_type = self.name(tnode, "plug_type", tpath, PLUG_TYPES)
            plug_name = self.name(tnode, "plug_name", tpath, tuple(PLUG_NAMES.values()))
            port_type = self.name(tnode, "port_type", tpath, PLUG_TYPES)
            port_name = self.name(tnode, "port_name", tpath, (*NIC_PORTS, *SC_PORTS))
            module = self.name(tnode, "target_module_name", tpath, ALL_MODULES)
            time_limit = self.number(tnode, "time_limit", tpath, "s")
            self.in_range(
                time_limit,
                _join(tpath, "time_limit"),
                1.0,
                math.inf,
                "s",
                "must be a positive whole number of seconds",
            )
            if time_limit != int(time_limit):
                raise ConfigTypeError(
                    _join(tpath, "time_limit"),
                    time_limit,
                    "a whole number of seconds (the engine reads it as an unsigned integer)",
                    source=self.source,
                )

            def bad(key: str, value: Any, expected: str, tpath: str = tpath) -> InconsistentTaskError:
                return InconsistentTaskError(_join(tpath, key), value, expected, source=self.source)

            if plug_name != PLUG_NAMES[plug_type]:
                raise bad(
                    "plug_name",
                    plug_name,
                    f"plug_type {plug_type!r} needs plug_name {PLUG_NAMES[plug_type]!r}",
                )
            if port_type != plug_type:
                raise bad("port_type", port_type, f"must equal plug_type {plug_type!r}")
            gripper_plug = cables[cable_name].gripper_plug_type
            if gripper_plug != plug_type:
                raise bad(
                    "plug_type",
                    plug_type,
                    f"cable {cable_name!r} is {cables[cable_name].cable_type!r}, which holds the "
                    f"{gripper_plug} end in the gripper; use plug_type {gripper_plug!r} or cable_type "
                    f"{CABLE_TYPE_FOR_PLUG[plug_type]!r}",
                )
            if module not in present:
                raise bad(
                    "target_module_name",
                    module,
                    f"module is not present on the board (its rail {board.module_rail(module)} has "
                    f"entity_present False); present modules: {', '.join(present) or '(none)'}",
                )
            if _MODULE_PLUG[module] != port_type:
                ok = [m for m in present if _MODULE_PLUG[m] == port_type]
                raise bad(
                    "target_module_name",
                    module,
                    f"{module!r} takes {_MODULE_PLUG[module]} plugs, not {port_type}; present {port_type} "
                    f"modules: {', '.join(ok) or '(none)'}",
                )
            if port_name not in MODULE_PORTS[module]:
                raise bad("port_name", port_name, f"{module!r} has ports {', '.join(MODULE_PORTS[module])}")
            out.append(
                Task(
                    tname,
                    cable_type,
                    cable_name,
                    plug_type,
                    plug_name,
                    port_type,
                    port_name,
                    module,
                    time_limit,
                )
            )
        return tuple(out)

    def grasps(self, tasks: tuple[Task, ...], cables: Mapping[str, CableConfig], path: str) -> None:
        """Grasp offset near nominal for every cable a task names or the gripper holds."""
        plug_of = {c.name: c.gripper_plug_type for c in cables.values() if c.attach_cable_to_gripper}
        plug_of.update({t.cable_name: t.plug_type for t in tasks})
        for cname, plug in plug_of.items():
            if plug is None:
                continue
            cable = cables[cname]
            ppath = _join(_join(path, cname), "pose")
            tol = GRIPPER_OFFSET_TOLERANCE
            for axis, value, nominal in zip(
                "xyz", cable.gripper_offset_xyz, NOMINAL_GRIPPER_OFFSET[plug], strict=True
            ):
                self.in_range(
                    value,
                    _join(ppath, f"gripper_offset.{axis}"),
                    nominal - tol,
                    nominal + tol,
                    "m",
                    f"nominal {plug} grasp offset {axis} = {nominal} m +- {tol} m",
                )
            for key, value, nominal in zip(
                ("roll", "pitch", "yaw"), (cable.roll, cable.pitch, cable.yaw), NOMINAL_CABLE_RPY, strict=True
            ):
                wrapped = nominal + (value - nominal + math.pi) % (2 * math.pi) - math.pi
                if abs(wrapped - nominal) > GRIPPER_RPY_TOLERANCE + _TOL:
                    raise OutOfRangeError(
                        _join(ppath, key),
                        value,
                        nominal - GRIPPER_RPY_TOLERANCE,
                        nominal + GRIPPER_RPY_TOLERANCE,
                        "rad",
                        note=f"nominal cable {key} = {nominal} rad +- {GRIPPER_RPY_TOLERANCE} rad",
                        source=self.source,
                    )


def parse_trials(text: str, source: str = "<string>", *, strict_limits: bool = False) -> TrialSet:
    """Parse and validate an engine trial config. Raises an :class:`InsertkitConfigError` subclass.

    ``strict_limits=True`` checks rail translations against the file's own ``task_board_limits`` only; the
    default also admits what the engine's built-in clamp admits (module docstring), so the engine's sample
    loads unmodified.
    """
    try:
        root = yaml.load(text, Loader=_Loader)  # _Loader is a safe loader
    except yaml.MarkedYAMLError as exc:
        mark = exc.problem_mark or exc.context_mark
        problem = ": ".join(p for p in (exc.context, exc.problem) if p) or str(exc)
        raise ConfigSyntaxError(
            problem,
            line=mark.line + 1 if mark else None,
            column=mark.column + 1 if mark else None,
            source=source,
        ) from exc
    except yaml.YAMLError as exc:
        raise ConfigSyntaxError(str(exc), line=None, column=None, source=source) from exc
    return _Parser(source, strict_limits).document(root)


def load_trials(path: str | os.PathLike[str], *, strict_limits: bool = False) -> TrialSet:
    """Read and validate an engine trial config file (see :func:`parse_trials`)."""
    p = Path(path)
    return parse_trials(p.read_text(encoding="utf-8"), source=str(p), strict_limits=strict_limits)


# ----------------------------------------------------------------------------------------------------
# Writing
# ----------------------------------------------------------------------------------------------------
class _Dumper(_SafeDumperBase):
    """Writes booleans as ``True``/``False`` like the engine's file; never emits aliases."""

    def ignore_aliases(self, data: Any) -> bool:
        return True


_Dumper.add_representer(
    bool, lambda d, v: d.represent_scalar("tag:yaml.org,2002:bool", "True" if v else "False")
)

_HEADER = "# AIC engine trial configuration (written by insertkit.board.config).\n"


def _num(v: float) -> float | int:
    return int(v) if float(v).is_integer() and abs(v) < 2**53 else float(v)


def _to_document(ts: TrialSet) -> dict[str, Any]:
    doc: dict[str, Any] = {k: copy.deepcopy(v) for k, v in ts.extra.items()}
    doc["task_board_limits"] = {
        kind: {"min_translation": float(lim.min_translation), "max_translation": float(lim.max_translation)}
        for kind, lim in (
            ("nic_rail", ts.limits.nic_rail),
            ("sc_rail", ts.limits.sc_rail),
            ("mount_rail", ts.limits.mount_rail),
        )
    }
    trials: dict[str, Any] = {}
    for trial in ts.trials:
        p = trial.board.pose
        board: dict[str, Any] = {
            "pose": {"x": p.x, "y": p.y, "z": p.z, "roll": p.roll, "pitch": p.pitch, "yaw": p.yaw}
        }
        for rail, ent in trial.board.rails.items():
            if not ent.present:
                board[rail] = {"entity_present": False}
                continue
            board[rail] = {
                "entity_present": True,
                "entity_name": ent.name if ent.name is not None else "",
                "entity_pose": {
                    "translation": ent.translation,
                    "roll": ent.roll,
                    "pitch": ent.pitch,
                    "yaw": ent.yaw,
                },
            }
        cables = {
            c.name: {
                "pose": {
                    "gripper_offset": dict(zip(("x", "y", "z"), c.gripper_offset_xyz, strict=True)),
                    "roll": c.roll,
                    "pitch": c.pitch,
                    "yaw": c.yaw,
                },
                "attach_cable_to_gripper": c.attach_cable_to_gripper,
                "cable_type": c.cable_type,
            }
            for c in trial.cables.values()
        }
        tasks = {
            t.name: {
                "cable_type": t.cable_type,
                "cable_name": t.cable_name,
                "plug_type": t.plug_type,
                "plug_name": t.plug_name,
                "port_type": t.port_type,
                "port_name": t.port_name,
                "target_module_name": t.target_module_name,
                "time_limit": _num(t.time_limit),  # the engine reads an unsigned integer
            }
            for t in trial.tasks
        }
        trials[trial.name] = {"scene": {"task_board": board, "cables": cables}, "tasks": tasks}
    doc["trials"] = trials
    doc["robot"] = {"home_joint_positions": dict(zip(HOME_JOINT_NAMES, ts.home_joint_positions, strict=True))}
    return doc


def _emit(doc: dict[str, Any], stream: io.TextIOBase | Any) -> None:
    stream.write(_HEADER)
    yaml.dump(
        doc, stream, Dumper=_Dumper, sort_keys=False, default_flow_style=False, allow_unicode=True, width=110
    )


def dump_trials(trial_set: TrialSet) -> str:
    """YAML text in the engine's shape. Does not validate (``parse_trials(dump_trials(ts))`` does)."""
    buf = io.StringIO()
    _emit(_to_document(trial_set), buf)
    return buf.getvalue()


def save_trials(trial_set: TrialSet, path: str | os.PathLike[str]) -> None:
    """Validate and write atomically: write a temp file in the same directory, re-parse it, then
    ``os.replace`` it over ``path``. On any error ``path`` is untouched and the temp file is removed."""
    target = Path(path)
    doc = _to_document(trial_set)
    fd, tmp_name = tempfile.mkstemp(prefix=f".{target.name}.", suffix=".tmp", dir=target.parent)
    tmp = Path(tmp_name)
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as f:
            _emit(doc, f)
            f.flush()
            os.fsync(f.fileno())
        parse_trials(
            tmp.read_text(encoding="utf-8"), source=str(target)
        )  # never replace with an invalid file
        try:
            mode = target.stat().st_mode & 0o777
        except FileNotFoundError:
            umask = os.umask(0)
            os.umask(umask)
            mode = 0o666 & ~umask
        os.chmod(tmp, mode)
        os.replace(tmp, target)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            tmp.unlink()
        raise
    with contextlib.suppress(OSError):  # make the rename durable where the platform allows it
        dfd = os.open(target.parent, os.O_RDONLY)
        try:
            os.fsync(dfd)
        finally:
            os.close(dfd)


# ----------------------------------------------------------------------------------------------------
# Random trials
# ----------------------------------------------------------------------------------------------------
def engine_scoring_section() -> dict[str, Any]:
    """The ``scoring`` block of the engine's sample config (topics the scorer records); the engine refuses a
    config without one. A fresh copy each call."""
    topics = [
        ("/joint_states", "sensor_msgs/msg/JointState", False),
        ("/tf", "tf2_msgs/msg/TFMessage", False),
        ("/tf_static", "tf2_msgs/msg/TFMessage", True),
        ("/scoring/tf", "tf2_msgs/msg/TFMessage", False),
        ("/aic/gazebo/contacts/off_limit", "ros_gz_interfaces/msg/Contacts", False),
        ("/fts_broadcaster/wrench", "geometry_msgs/msg/WrenchStamped", False),
        ("/aic_controller/joint_commands", "aic_control_interfaces/msg/JointMotionUpdate", False),
        ("/aic_controller/pose_commands", "aic_control_interfaces/msg/MotionUpdate", False),
        ("/scoring/insertion_event", "std_msgs/msg/String", False),
        ("/aic_controller/controller_state", "aic_control_interfaces/msg/ControllerState", False),
    ]
    out = []
    for name, typ, latched in topics:
        topic: dict[str, Any] = {"name": name, "type": typ}
        if latched:
            topic["latched"] = True
        out.append({"topic": topic})
    return {"topics": out}


def _uniform(rng: np.random.Generator, lo: float, hi: float) -> float:
    return float(min(max(rng.uniform(lo, hi), lo), hi))


def random_trial(
    rng: np.random.Generator,
    plug_type: str | None = None,
    limits: BoardLimits = GENERATOR_LIMITS,
    name: str = "trial_1",
) -> Trial:
    """A random trial within ``limits`` (default :data:`GENERATOR_LIMITS`, see there for why).

    Board x, y, yaw uniform in :data:`BOARD_X_RANGE`, :data:`BOARD_Y_RANGE`, :data:`BOARD_YAW_RANGE`
    (z, roll, pitch fixed); 1-5 NIC cards on distinct random rails (translation uniform in
    ``limits.nic_rail``, yaw uniform in +-10 deg); 1-2 SC ports (translation in ``limits.sc_rail``, yaw 0);
    each mount rail present with probability 1/2 (translation in ``limits.mount_rail``). The target is a
    random present module of ``plug_type`` (``None``: sfp or sc with equal odds), with a random port on a
    NIC card. One cable ``cable_0`` at the nominal grasp; one task ``task_1``, time limit 180 s. The same
    generator state gives the same trial.
    """
    if plug_type is not None and plug_type not in PLUG_TYPES:
        raise UnknownNameError("plug_type", plug_type, PLUG_TYPES)
    pose = Pose6(
        _uniform(rng, *BOARD_X_RANGE),
        _uniform(rng, *BOARD_Y_RANGE),
        BOARD_Z,
        BOARD_ROLL,
        BOARD_PITCH,
        _uniform(rng, *BOARD_YAW_RANGE),
    )
    rails = {r: RailEntity.absent() for r in ALL_RAILS}
    n_nic = int(rng.integers(1, len(NIC_RAILS) + 1))
    for i in sorted(int(i) for i in rng.choice(len(NIC_RAILS), size=n_nic, replace=False)):
        t = _uniform(rng, limits.nic_rail.min_translation, limits.nic_rail.max_translation)
        yaw = _uniform(rng, -NIC_YAW_LIMIT, NIC_YAW_LIMIT)
        rails[NIC_RAILS[i]] = RailEntity(True, f"nic_card_{i}", t, 0.0, 0.0, yaw)
    n_sc = int(rng.integers(1, len(SC_RAILS) + 1))
    for i in sorted(int(i) for i in rng.choice(len(SC_RAILS), size=n_sc, replace=False)):
        t = _uniform(rng, limits.sc_rail.min_translation, limits.sc_rail.max_translation)
        rails[SC_RAILS[i]] = RailEntity(True, f"sc_mount_{i}", t, 0.0, 0.0, 0.0)
    for rail in MOUNT_RAILS:
        if rng.random() < 0.5:
            t = _uniform(rng, limits.mount_rail.min_translation, limits.mount_rail.max_translation)
            rails[rail] = RailEntity(True, rail.replace("_rail", ""), t, 0.0, 0.0, 0.0)
    board = BoardConfig(pose, rails)

    plug = plug_type if plug_type is not None else ("sfp" if rng.random() < 0.5 else "sc")
    candidates = [m for m in board.present_modules() if _MODULE_PLUG[m] == plug]
    module = candidates[int(rng.integers(len(candidates)))]
    ports = MODULE_PORTS[module]
    port = ports[int(rng.integers(len(ports)))] if len(ports) > 1 else ports[0]
    cable = CableConfig(
        "cable_0", NOMINAL_GRIPPER_OFFSET[plug], *NOMINAL_CABLE_RPY, True, CABLE_TYPE_FOR_PLUG[plug]
    )
    task = Task("task_1", "sfp_sc", cable.name, plug, PLUG_NAMES[plug], plug, port, module, 180.0)
    return Trial(name=name, board=board, cables={cable.name: cable}, tasks=(task,))


def random_trial_set(
    seed: int,
    n: int,
    plug_type: str | None = None,
    limits: BoardLimits = GENERATOR_LIMITS,
) -> TrialSet:
    """``n`` random trials ``trial_1..trial_n`` from ``np.random.default_rng(seed)``, with the sample's
    home joints, ``task_board_limits = limits`` and the sample's ``scoring`` block, ready for
    :func:`save_trials`."""
    if n < 1:
        raise ValueError(f"random_trial_set needs n >= 1, got {n}")
    rng = np.random.default_rng(seed)
    trials = tuple(random_trial(rng, plug_type, limits, name=f"trial_{i + 1}") for i in range(n))
    return TrialSet(limits, trials, HOME_JOINT_POSITIONS, {"scoring": engine_scoring_section()})
