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

# The code lives in the modules below (none imports this one); re-exported so that existing
# `from insertkit.board.config import X` keeps working.
from .generator import random_trial, random_trial_set
from .limits import (
    BOARD_PITCH,
    BOARD_POSE_ACCEPTED,
    BOARD_ROLL,
    BOARD_X_RANGE,
    BOARD_Y_RANGE,
    BOARD_YAW_RANGE,
    BOARD_Z,
    DOCUMENTED_LIMITS,
    ENGINE_FALLBACK_LIMITS,
    ENGINE_SAMPLE_LIMITS,
    GRIPPER_OFFSET_TOLERANCE,
    GRIPPER_RPY_TOLERANCE,
    NIC_YAW_LIMIT,
    NOMINAL_CABLE_RPY,
    NOMINAL_GRIPPER_OFFSET,
    BoardLimits,
    RailLimits,
    accepted_limits,
)
from .limits import GENERATOR_LIMITS as GENERATOR_LIMITS
from .names import (
    ALL_MODULES,
    ALL_RAILS,
    CABLE_TYPE_FOR_PLUG,
    CABLE_TYPES,
    HOME_JOINT_NAMES,
    HOME_JOINT_POSITIONS,
    MODULE_PORTS,
    MOUNT_RAILS,
    NIC_PORTS,
    NIC_RAILS,
    PLUG_NAMES,
    PLUG_TYPES,
    SC_PORTS,
    SC_RAILS,
    TASK_CABLE_TYPES,
    module_for_rail,
    rail_kind,
)
from .names import PlugType as PlugType
from .names import RailKind as RailKind
from .trial import BoardConfig, CableConfig, Pose6, RailEntity, Task, Trial, TrialSet
from .trial_parse import load_trials, parse_trials
from .trial_write import dump_trials, engine_scoring_section, save_trials

__all__ = [
    "ALL_MODULES",
    "ALL_RAILS",
    "BOARD_PITCH",
    "BOARD_POSE_ACCEPTED",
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
