"""Read and validate the engine's trial YAML: the parser that walks the loaded document into
:mod:`insertkit.board.trial` dataclasses, :func:`parse_trials`, :func:`load_trials`.

One idea in one file (about 450 lines): the walk of one document format into the trial dataclasses, field by
field, with its error messages.
"""

from __future__ import annotations

import copy
import math
import os
from collections import Counter
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import yaml

from insertkit.bounded_yaml import DocumentTooLargeError
from insertkit.errors import quoted

from .engine_yaml import load_bounded
from .exceptions import (
    ConfigSyntaxError,
    ConfigTypeError,
    InconsistentTaskError,
    MissingFieldError,
    OutOfRangeError,
)
from .limits import (
    _TOL,
    BOARD_POSE_ACCEPTED,
    ENGINE_FALLBACK_LIMITS,
    GRIPPER_OFFSET_TOLERANCE,
    GRIPPER_RPY_TOLERANCE,
    NIC_YAW_LIMIT,
    NOMINAL_CABLE_RPY,
    NOMINAL_GRIPPER_OFFSET,
    BoardLimits,
    RailLimits,
    accepted_limits,
)
from .names import (
    _MODULE_PLUG,
    ALL_MODULES,
    ALL_RAILS,
    CABLE_TYPE_FOR_PLUG,
    CABLE_TYPES,
    HOME_JOINT_NAMES,
    MODULE_PORTS,
    MOUNT_RAILS,
    NIC_PORTS,
    NIC_RAILS,
    PLUG_NAMES,
    PLUG_TYPES,
    SC_PORTS,
    SC_RAILS,
    TASK_CABLE_TYPES,
    rail_kind,
)
from .trial import BoardConfig, CableConfig, Pose6, RailEntity, Task, Trial, TrialSet
from .trial_fields import _FieldReader, _join

__all__ = ["load_trials", "parse_trials"]


class _Parser(_FieldReader):
    def __init__(self, source: str, strict_limits: bool) -> None:
        self.source = source
        self.strict_limits = strict_limits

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
        names = [self.key_name(key) for key in trials_node]
        dup = next((n for n, count in Counter(names).items() if count > 1), None)
        if dup is not None:  # keys 1 and '1' are two keys of the mapping but one trial name
            keys = " and ".join(quoted(k) for k in trials_node if self.key_name(k) == dup)
            raise InconsistentTaskError(
                _join("trials", dup), dup, f"keys {keys} name the same trial; rename one", source=self.source
            )
        trials = tuple(
            self.trial(name, node, limits) for name, node in zip(names, trials_node.values(), strict=True)
        )
        extra = {
            self.key_name(k, ""): copy.deepcopy(v)
            for k, v in root.items()
            if k not in ("task_board_limits", "robot", "trials")
        }
        return TrialSet(limits=limits, trials=trials, home_joint_positions=home, extra=extra)

    def key_name(self, key: Any, path: str = "trials") -> str:
        """A key (a trial's: its name) as text: a string, or a plain number or bool (YAML reads `1:` as an
        int); anything else (a 400-digit number) is a ConfigTypeError."""
        if isinstance(key, str):
            return key
        if isinstance(key, bool | float | None) or (isinstance(key, int) and key.bit_length() < 64):
            return str(key)
        raise ConfigTypeError(_join(path, key), key, "a name (a string)", source=self.source)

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
        for k in keys:
            lo, hi = BOARD_POSE_ACCEPTED[k]
            unit = "rad" if k in ("roll", "pitch", "yaw") else "m"
            self.in_range(getattr(pose, k), _join(ppath, k), lo, hi, unit, "the board lies on the table")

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
    default also admits what the engine's built-in clamp admits (:mod:`insertkit.board.config`), so the
    engine's sample loads unmodified.
    """
    try:
        root = load_bounded(text)  # a safe loader, within a budget of nodes and depth
    except DocumentTooLargeError as exc:
        mark = exc.mark
        raise ConfigSyntaxError(
            exc.problem,
            line=mark.line + 1 if mark else None,
            column=mark.column + 1 if mark else None,
            source=source,
        ) from None
    except RecursionError:  # deep nesting can exhaust the composer before the budget is checked
        raise ConfigSyntaxError("nested too deeply", line=None, column=None, source=source) from None
    except yaml.MarkedYAMLError as exc:
        mark = exc.problem_mark or exc.context_mark
        problem = ": ".join(p for p in (exc.context, exc.problem) if p) or str(exc)
        raise ConfigSyntaxError(
            problem,
            line=mark.line + 1 if mark else None,
            column=mark.column + 1 if mark else None,
            source=source,
        ) from exc
    except yaml.YAMLError as exc:  # a ReaderError (a control character) says where on a second line
        raise ConfigSyntaxError(" ".join(str(exc).split()), line=None, column=None, source=source) from exc
    return _Parser(source, strict_limits).document(root)


def load_trials(path: str | os.PathLike[str], *, strict_limits: bool = False) -> TrialSet:
    """Read and validate an engine trial config file (see :func:`parse_trials`); a file that cannot be
    read or is not UTF-8 text is a ConfigSyntaxError too."""
    p = Path(path)
    try:
        data = p.read_bytes()
    except OSError as e:
        raise ConfigSyntaxError(
            f"cannot read the file ({e.strerror or e})", line=None, column=None, source=str(p)
        ) from None
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as e:
        raise ConfigSyntaxError(
            f"not UTF-8 text (byte 0x{data[e.start]:02x} at offset {e.start}); a trial config is a YAML "
            "text file",
            line=None,
            column=None,
            source=str(p),
        ) from None
    return parse_trials(text, source=str(p), strict_limits=strict_limits)
