"""Tests for insertkit.board.config's bad input: one specific exception per way to be wrong, naming the
field, the value and what is allowed; malformed YAML with its line and column; errors that pickle."""

from __future__ import annotations

import copy
import pickle
from collections.abc import Callable
from typing import Any

import pytest

from insertkit.board import config as cfg
from insertkit.board.exceptions import (
    ConfigSyntaxError,
    ConfigTypeError,
    InconsistentTaskError,
    InsertkitConfigError,
    MissingFieldError,
    OutOfRangeError,
    UnknownNameError,
)
from tests.test_board_config import _doc, _parse_doc, sample_text  # noqa: F401  (sample_text: a fixture)

# ----------------------------------------------------------------------------------------------------
# Bad input: one specific exception per way to be wrong, with path, value and what is allowed
# ----------------------------------------------------------------------------------------------------
TB1 = ("trials", "trial_1", "scene", "task_board")
TASK1 = ("trials", "trial_1", "tasks", "task_1")
CAB1 = ("trials", "trial_1", "scene", "cables", "cable_0")


def _set(*keys: Any, value: Any) -> Callable[[dict[str, Any]], None]:
    def apply(doc: dict[str, Any]) -> None:
        node = doc
        for k in keys[:-1]:
            node = node[k]
        node[keys[-1]] = value

    return apply


def _delete(*keys: Any) -> Callable[[dict[str, Any]], None]:
    def apply(doc: dict[str, Any]) -> None:
        node = doc
        for k in keys[:-1]:
            node = node[k]
        del node[keys[-1]]

    return apply


def _second_attached_cable(doc: dict[str, Any]) -> None:
    cables = doc["trials"]["trial_1"]["scene"]["cables"]
    cables["cable_9"] = copy.deepcopy(cables["cable_0"])


BAD_CASES: list[tuple[str, Callable[[dict[str, Any]], None], type[InsertkitConfigError], list[str]]] = [
    (
        "unknown rail",
        _set(*TB1, "nic_rail_5", value={"entity_present": False}),
        UnknownNameError,
        [
            "trials.trial_1.scene.task_board.nic_rail_5",
            "'nic_rail_5'",
            "nic_rail_0",
            "sc_mount_rail_1",
            "pose",
        ],
    ),
    (
        "unknown port",
        _set(*TASK1, "port_name", value="sfp_port_2"),
        UnknownNameError,
        ["trials.trial_1.tasks.task_1.port_name", "'sfp_port_2'", "sfp_port_0, sfp_port_1, sc_port_base"],
    ),
    (
        "unknown module",
        _set(*TASK1, "target_module_name", value="nic_card_mount_7"),
        UnknownNameError,
        [
            "trials.trial_1.tasks.task_1.target_module_name",
            "'nic_card_mount_7'",
            "nic_card_mount_4",
            "sc_port_1",
        ],
    ),
    (
        "unknown plug type",
        _set(*TASK1, "plug_type", value="lc"),
        UnknownNameError,
        ["trials.trial_1.tasks.task_1.plug_type", "'lc'", "sfp, sc"],
    ),
    (
        "unknown cable name",
        _set(*TASK1, "cable_name", value="cable_9"),
        UnknownNameError,
        ["trials.trial_1.tasks.task_1.cable_name", "'cable_9'", "cable_0"],
    ),
    (
        "unknown cable type",
        _set(*CAB1, "cable_type", value="lc_cable"),
        UnknownNameError,
        ["trials.trial_1.scene.cables.cable_0.cable_type", "sfp_sc_cable, sfp_sc_cable_reversed"],
    ),
    (
        "unknown key in entity pose",
        _set(*TB1, "nic_rail_0", "entity_pose", "height", value=0.1),
        UnknownNameError,
        ["trials.trial_1.scene.task_board.nic_rail_0.entity_pose.height", "translation, roll, pitch, yaw"],
    ),
    (
        "NIC translation out of range",
        _set(
            "trials", "trial_2", "scene", "task_board", "nic_rail_1", "entity_pose", "translation", value=0.05
        ),
        OutOfRangeError,
        ["trials.trial_2.scene.task_board.nic_rail_1.entity_pose.translation", "0.05", "[-0.048, 0.036] m"],
    ),
    (
        "SC translation out of range",
        _set(*TB1, "sc_rail_0", "entity_pose", "translation", value=-0.07),
        OutOfRangeError,
        ["trials.trial_1.scene.task_board.sc_rail_0.entity_pose.translation", "-0.07", "[-0.06, 0.055] m"],
    ),
    (
        "mount translation out of range",
        _set(*TB1, "lc_mount_rail_0", "entity_pose", "translation", value=0.1),
        OutOfRangeError,
        ["trials.trial_1.scene.task_board.lc_mount_rail_0.entity_pose.translation", "[-0.09625, 0.09625] m"],
    ),
    (
        "NIC yaw out of range",
        _set(*TB1, "nic_rail_0", "entity_pose", "yaw", value=0.2),
        OutOfRangeError,
        [
            "trials.trial_1.scene.task_board.nic_rail_0.entity_pose.yaw",
            "0.2",
            "[-0.174533, 0.174533] rad",
            "10 deg",
        ],
    ),
    (
        "grasp offset out of range",
        _set(*CAB1, "pose", "gripper_offset", "z", value=0.06),
        OutOfRangeError,
        ["trials.trial_1.scene.cables.cable_0.pose.gripper_offset.z", "0.06", "[0.03245, 0.05245] m"],
    ),
    (
        "grasp offset x out of range",
        _set(*CAB1, "pose", "gripper_offset", "x", value=-0.011),
        OutOfRangeError,
        ["trials.trial_1.scene.cables.cable_0.pose.gripper_offset.x", "-0.011", "[-0.01, 0.01] m"],
    ),
    (
        "grasp orientation out of range",
        _set(*CAB1, "pose", "roll", value=0.7),
        OutOfRangeError,
        ["trials.trial_1.scene.cables.cable_0.pose.roll", "0.7", "[0.2432, 0.6432] rad"],
    ),
    (
        "time limit zero",
        _set(*TASK1, "time_limit", value=0),
        OutOfRangeError,
        ["trials.trial_1.tasks.task_1.time_limit", "0.0", "[1, inf] s"],
    ),
    (
        "time limit fractional",
        _set(*TASK1, "time_limit", value=12.5),
        ConfigTypeError,
        ["trials.trial_1.tasks.task_1.time_limit", "12.5", "whole number of seconds"],
    ),
    (
        "target not present",
        _set(*TASK1, "target_module_name", value="nic_card_mount_2"),
        InconsistentTaskError,
        [
            "trials.trial_1.tasks.task_1.target_module_name",
            "'nic_card_mount_2'",
            "nic_rail_2",
            "nic_card_mount_0",
        ],
    ),
    (
        "port type != plug type",
        _set(*TASK1, "port_type", value="sc"),
        InconsistentTaskError,
        ["trials.trial_1.tasks.task_1.port_type", "'sc'", "plug_type 'sfp'"],
    ),
    (
        "plug name for the other plug",
        _set(*TASK1, "plug_name", value="sc_tip"),
        InconsistentTaskError,
        ["trials.trial_1.tasks.task_1.plug_name", "'sc_tip'", "'sfp_tip'"],
    ),
    (
        "port not on that module",
        _set(*TASK1, "port_name", value="sc_port_base"),
        InconsistentTaskError,
        ["trials.trial_1.tasks.task_1.port_name", "'sc_port_base'", "sfp_port_0, sfp_port_1"],
    ),
    (
        "cable holds the other plug",
        _set("trials", "trial_3", "scene", "cables", "cable_1", "cable_type", value="sfp_sc_cable"),
        InconsistentTaskError,
        ["trials.trial_3.tasks.task_1.plug_type", "'sc'", "sfp_sc_cable_reversed"],
    ),
    (
        "two cables attached",
        _second_attached_cable,
        InconsistentTaskError,
        ["trials.trial_1.scene.cables.cable_9.attach_cable_to_gripper", "only one"],
    ),
    (
        "missing task field",
        _delete(*TASK1, "port_name"),
        MissingFieldError,
        ["trials.trial_1.tasks.task_1.port_name", "missing"],
    ),
    (
        "missing translation",
        _delete(*TB1, "sc_rail_0", "entity_pose", "translation"),
        MissingFieldError,
        ["trials.trial_1.scene.task_board.sc_rail_0.entity_pose.translation", "number in m"],
    ),
    (
        "missing NIC rail",
        _delete(*TB1, "nic_rail_3"),
        MissingFieldError,
        ["trials.trial_1.scene.task_board.nic_rail_3"],
    ),
    ("missing limits", _delete("task_board_limits"), MissingFieldError, ["task_board_limits"]),
    (
        "missing home joint",
        _delete("robot", "home_joint_positions", "elbow_joint"),
        MissingFieldError,
        ["robot.home_joint_positions.elbow_joint"],
    ),
    (
        "translation not a number",
        _set(*TB1, "nic_rail_0", "entity_pose", "translation", value="far"),
        ConfigTypeError,
        ["trials.trial_1.scene.task_board.nic_rail_0.entity_pose.translation", "'far'", "number in m"],
    ),
    (
        "entity_present not a bool",
        _set(*TB1, "nic_rail_1", "entity_present", value="maybe"),
        ConfigTypeError,
        ["trials.trial_1.scene.task_board.nic_rail_1.entity_present", "'maybe'", "True or False"],
    ),
]


@pytest.mark.parametrize(
    ("mutate", "exc", "needles"), [c[1:] for c in BAD_CASES], ids=[c[0] for c in BAD_CASES]
)
def test_bad_input_raises_specific_error(
    sample_text: str,  # noqa: F811
    mutate: Callable[[dict[str, Any]], None],
    exc: type[InsertkitConfigError],
    needles: list[str],
) -> None:
    doc = _doc(sample_text)
    mutate(doc)
    with pytest.raises(exc) as ei:
        _parse_doc(doc)
    msg = str(ei.value)
    assert isinstance(ei.value, ValueError)
    assert msg.startswith("mutated.yaml: ")
    for needle in needles:
        assert needle in msg, f"{needle!r} not in {msg!r}"
    assert ei.value.path is not None and ei.value.path in msg


def test_malformed_yaml_reports_line_and_column() -> None:
    text = "trials:\n  trial_1:\n    scene: [1, 2\n    tasks: {}\n"
    with pytest.raises(ConfigSyntaxError) as ei:
        cfg.parse_trials(text, source="broken.yaml")
    err = ei.value
    assert err.line is not None and err.column is not None and err.line >= 3
    assert f"line {err.line}, column {err.column}" in str(err)
    assert str(err).startswith("broken.yaml: ")


def test_duplicate_key_is_a_syntax_error(sample_text: str) -> None:  # noqa: F811
    text = sample_text.replace("          nic_rail_1:\n", "          nic_rail_0:\n", 1)
    with pytest.raises(ConfigSyntaxError) as ei:
        cfg.parse_trials(text)
    assert "duplicate key 'nic_rail_0'" in str(ei.value)
    assert ei.value.line is not None


def test_non_mapping_document() -> None:
    with pytest.raises(ConfigTypeError):
        cfg.parse_trials("")
    with pytest.raises(ConfigTypeError):
        cfg.parse_trials("- 1\n- 2\n")


def test_translation_checked_against_the_files_own_limits(sample_text: str) -> None:  # noqa: F811
    doc = _doc(sample_text)
    doc["task_board_limits"]["nic_rail"] = {"min_translation": -0.1, "max_translation": 0.1}
    doc["trials"]["trial_1"]["scene"]["task_board"]["nic_rail_0"]["entity_pose"]["translation"] = 0.08
    assert _parse_doc(doc).trials[0].board.rails["nic_rail_0"].translation == 0.08
    doc["trials"]["trial_1"]["scene"]["task_board"]["nic_rail_0"]["entity_pose"]["translation"] = 0.11
    with pytest.raises(OutOfRangeError, match=r"\[-0\.1, 0\.1\] m"):
        _parse_doc(doc)


def test_errors_pickle_and_keep_fields(sample_text: str) -> None:  # noqa: F811
    doc = _doc(sample_text)
    _set(*TB1, "nic_rail_0", "entity_pose", "yaw", value=0.3)(doc)
    with pytest.raises(OutOfRangeError) as ei:
        _parse_doc(doc)
    err = ei.value
    assert (err.value, err.unit, err.low, err.high) == (0.3, "rad", -cfg.NIC_YAW_LIMIT, cfg.NIC_YAW_LIMIT)
    again = pickle.loads(pickle.dumps(err))
    assert type(again) is OutOfRangeError and str(again) == str(err)
