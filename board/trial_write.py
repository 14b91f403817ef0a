"""Write a :class:`~insertkit.board.trial.TrialSet` back as the engine's trial YAML (:func:`dump_trials`,
atomic and validated :func:`save_trials`) and the engine sample's ``scoring`` block.
"""

from __future__ import annotations

import contextlib
import copy
import io
import os
import tempfile
from pathlib import Path
from typing import Any

import yaml

from .engine_yaml import _Dumper
from .names import HOME_JOINT_NAMES
from .trial import TrialSet
from .trial_parse import parse_trials

__all__ = ["dump_trials", "engine_scoring_section", "save_trials"]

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
