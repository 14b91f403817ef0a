"""Tests for insertkit.board.config: the engine's sample config, round trips, writing, the generator (its bad
input: test_board_config_errors.py)."""

from __future__ import annotations

import math
import os
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml

from insertkit.board import config as cfg
from insertkit.board.exceptions import OutOfRangeError, UnknownNameError

_REPO = Path(__file__).resolve().parents[1]
_DATASET_COPY = _REPO / "datasets" / "aic_sample_config.yaml"
_SHARED = _REPO.parent / "shared/reference/aic_sample_config.yaml"
SAMPLE = _DATASET_COPY if _DATASET_COPY.exists() else _SHARED


@pytest.fixture(scope="module")
def sample_text() -> str:
    return SAMPLE.read_text(encoding="utf-8")


@pytest.fixture(scope="module")
def sample(sample_text: str) -> cfg.TrialSet:
    return cfg.parse_trials(sample_text, source=str(SAMPLE))


_YAML_LOADER = getattr(yaml, "CSafeLoader", yaml.SafeLoader)
_YAML_DUMPER = getattr(yaml, "CSafeDumper", yaml.SafeDumper)


def _doc(text: str) -> dict[str, Any]:
    return yaml.load(text, Loader=_YAML_LOADER)


def _parse_doc(doc: dict[str, Any]) -> cfg.TrialSet:
    text = yaml.dump(doc, Dumper=_YAML_DUMPER, sort_keys=False)
    return cfg.parse_trials(text, source="mutated.yaml")


# ----------------------------------------------------------------------------------------------------
# The engine's sample
# ----------------------------------------------------------------------------------------------------
def test_dataset_copy_is_verbatim() -> None:
    assert _DATASET_COPY.exists()
    if _SHARED.exists():
        assert _DATASET_COPY.read_bytes() == _SHARED.read_bytes()


def test_sample_loads_unmodified(sample: cfg.TrialSet) -> None:
    assert [t.name for t in sample.trials] == ["trial_1", "trial_2", "trial_3"]
    assert sample.limits == cfg.ENGINE_SAMPLE_LIMITS
    assert sample.home_joint_positions == pytest.approx(cfg.HOME_JOINT_POSITIONS)
    assert list(sample.extra) == ["scoring"]
    assert len(sample.extra["scoring"]["topics"]) == 10

    t1, t2, t3 = sample.trials
    assert t1.board.pose == cfg.Pose6(0.15, -0.2, 1.14, 0.0, 0.0, 3.1415)
    assert t3.board.pose == cfg.Pose6(0.17, 0.0, 1.14, 0.0, 0.0, 3.0)
    assert list(t1.board.rails) == list(cfg.ALL_RAILS)  # file order == canonical order here

    assert t1.board.present_modules() == ["nic_card_mount_0", "sc_port_0"]
    assert t2.board.present_modules() == ["nic_card_mount_1", "sc_port_0"]
    assert t3.board.present_modules() == ["sc_port_1"]
    assert t1.board.rails["nic_rail_0"].translation == 0.036
    assert t1.board.rails["nic_rail_0"].name == "nic_card_0"  # kept, but naming follows the rail
    assert t2.board.rails["nic_rail_1"].translation == 0.036
    assert t1.board.rails["sc_rail_0"].translation == 0.042
    assert t1.board.rails["sc_rail_0"].yaw == 0.1
    assert t3.board.rails["sc_rail_1"].translation == -0.055
    assert t3.board.rails["sc_mount_rail_0"].translation == -0.03
    assert not t3.board.rails["nic_rail_0"].present
    assert t1.board.module_rail("nic_card_mount_0") == "nic_rail_0"
    assert t3.board.module_rail("sc_port_1") == "sc_rail_1"

    for trial, module, port, plug in [
        (t1, "nic_card_mount_0", "sfp_port_0", "sfp"),
        (t2, "nic_card_mount_1", "sfp_port_0", "sfp"),
        (t3, "sc_port_1", "sc_port_base", "sc"),
    ]:
        assert len(trial.tasks) == 1
        task = trial.task
        assert (task.target_module_name, task.port_name, task.plug_type, task.port_type) == (
            module,
            port,
            plug,
            plug,
        )
        assert task.plug_name == cfg.PLUG_NAMES[plug]
        assert task.cable_type == "sfp_sc"
        assert task.time_limit == 180.0
        assert trial.cable.attach_cable_to_gripper
        assert trial.cable.gripper_plug_type == plug
        assert (trial.cable.roll, trial.cable.pitch, trial.cable.yaw) == cfg.NOMINAL_CABLE_RPY

    assert t1.cable.name == "cable_0" and t1.cable.cable_type == "sfp_sc_cable"
    assert t1.cable.gripper_offset_xyz == (0.0, 0.015385, 0.04245)
    assert t2.cable.gripper_offset_xyz == (0.0, 0.015385, 0.04545)  # 3 mm off nominal: accepted
    assert t3.cable.name == "cable_1" and t3.cable.cable_type == "sfp_sc_cable_reversed"
    assert t3.cable.gripper_offset_xyz == (0.0, 0.015385, 0.04045)


def test_load_trials_reads_a_path(tmp_path: Path, sample_text: str, sample: cfg.TrialSet) -> None:
    p = tmp_path / "c.yaml"
    p.write_text(sample_text, encoding="utf-8")
    assert cfg.load_trials(p) == sample
    assert cfg.load_trials(str(p)) == sample


def test_sample_exceeds_its_own_nic_limits_strict_mode_rejects_it(sample_text: str) -> None:
    # The sample's NIC translation 0.036 m is outside its own task_board_limits.nic_rail [-0.0215, 0.0234];
    # the engine as coded clamps with its fallback set (max 0.036), so the default mode accepts it.
    with pytest.raises(OutOfRangeError) as ei:
        cfg.parse_trials(sample_text, strict_limits=True)
    msg = str(ei.value)
    assert "trials.trial_1.scene.task_board.nic_rail_0.entity_pose.translation" in msg
    assert "0.036" in msg and "[-0.0215, 0.0234] m" in msg


def test_limit_sets_and_clamp(sample: cfg.TrialSet) -> None:
    assert cfg.BoardLimits.engine_sample() is cfg.ENGINE_SAMPLE_LIMITS
    assert cfg.BoardLimits.engine_fallback() is cfg.ENGINE_FALLBACK_LIMITS
    assert cfg.BoardLimits.documented() is cfg.DOCUMENTED_LIMITS
    assert cfg.ENGINE_FALLBACK_LIMITS.nic_rail == cfg.RailLimits(-0.048, 0.036)
    assert cfg.DOCUMENTED_LIMITS.mount_rail == cfg.RailLimits(0.0, 0.188)
    acc = cfg.accepted_limits(cfg.ENGINE_SAMPLE_LIMITS)
    assert acc.nic_rail == cfg.RailLimits(-0.048, 0.036)
    assert acc.sc_rail == cfg.RailLimits(-0.06, 0.055)
    assert acc.mount_rail == cfg.RailLimits(-0.09625, 0.09625)
    assert cfg.NIC_YAW_LIMIT == pytest.approx(0.1745, abs=1e-4)

    board = sample.trials[0].board
    assert board.clamped().rails["nic_rail_0"].translation == 0.036
    assert board.clamped(cfg.ENGINE_SAMPLE_LIMITS).rails["nic_rail_0"].translation == 0.0234
    assert not board.clamped().rails["nic_rail_1"].present
    with pytest.raises(UnknownNameError):
        board.module_rail("lc_mount_0")


def test_pose6_matrix_is_ros_rpy() -> None:
    pose = cfg.Pose6(0.1, -0.2, 1.14, 0.3, -0.4, 2.5)
    T = pose.to_matrix()
    assert T.shape == (4, 4) and T.dtype == np.float64
    r, p, y = 0.3, -0.4, 2.5
    Rx = np.array([[1, 0, 0], [0, math.cos(r), -math.sin(r)], [0, math.sin(r), math.cos(r)]])
    Ry = np.array([[math.cos(p), 0, math.sin(p)], [0, 1, 0], [-math.sin(p), 0, math.cos(p)]])
    Rz = np.array([[math.cos(y), -math.sin(y), 0], [math.sin(y), math.cos(y), 0], [0, 0, 1]])
    np.testing.assert_allclose(T[:3, :3], Rz @ Ry @ Rx, atol=1e-15)
    np.testing.assert_allclose(T[:3, 3], [0.1, -0.2, 1.14])
    np.testing.assert_allclose(T[3], [0, 0, 0, 1])
    # yaw pi/2 maps x to y
    np.testing.assert_allclose(
        cfg.Pose6(0, 0, 0, 0, 0, math.pi / 2).to_matrix()[:3, 0], [0, 1, 0], atol=1e-15
    )


# ----------------------------------------------------------------------------------------------------
# Round trip
# ----------------------------------------------------------------------------------------------------
def test_round_trip(sample: cfg.TrialSet) -> None:
    text = cfg.dump_trials(sample)
    again = cfg.parse_trials(text)
    assert again == sample
    assert cfg.dump_trials(again) == text  # stable
    doc = _doc(text)
    assert doc["trials"]["trial_1"]["scene"]["task_board"]["nic_rail_1"] == {"entity_present": False}
    assert doc["trials"]["trial_1"]["tasks"]["task_1"]["time_limit"] == 180
    assert isinstance(doc["trials"]["trial_1"]["tasks"]["task_1"]["time_limit"], int)  # engine reads size_t
    assert list(doc["robot"]["home_joint_positions"]) == list(cfg.HOME_JOINT_NAMES)
    assert doc["scoring"] == _doc(SAMPLE.read_text(encoding="utf-8"))["scoring"]
    assert "entity_present: True" in text  # same spelling as the engine's file


def test_missing_mount_rails_default_absent(sample_text: str) -> None:
    doc = _doc(sample_text)
    del doc["trials"]["trial_1"]["scene"]["task_board"]["sc_mount_rail_1"]
    ts = _parse_doc(doc)
    assert not ts.trials[0].board.rails["sc_mount_rail_1"].present
    assert cfg.parse_trials(cfg.dump_trials(ts)) == ts


# ----------------------------------------------------------------------------------------------------
# Atomic save
# ----------------------------------------------------------------------------------------------------
def test_save_trials_writes_loadable_file(tmp_path: Path, sample: cfg.TrialSet) -> None:
    target = tmp_path / "out.yaml"
    cfg.save_trials(sample, target)
    assert cfg.load_trials(target) == sample
    assert sorted(os.listdir(tmp_path)) == ["out.yaml"]


def test_save_trials_is_atomic_when_the_dump_fails(
    tmp_path: Path, sample: cfg.TrialSet, monkeypatch: pytest.MonkeyPatch
) -> None:
    target = tmp_path / "trials.yaml"
    target.write_text("original: true\n", encoding="utf-8")
    before = target.read_bytes()

    def half_then_boom(data: Any, stream: Any = None, **kwargs: Any) -> None:
        stream.write("trials:\n  trial_1:\n    scene:\n")  # half a document hits the temp file
        raise RuntimeError("disk on fire")

    monkeypatch.setattr(yaml, "dump", half_then_boom)
    with pytest.raises(RuntimeError, match="disk on fire"):
        cfg.save_trials(sample, target)
    assert target.read_bytes() == before
    assert sorted(os.listdir(tmp_path)) == ["trials.yaml"]  # no temp file left


def test_save_trials_refuses_an_invalid_trial_set(tmp_path: Path, sample: cfg.TrialSet) -> None:
    target = tmp_path / "trials.yaml"
    target.write_text("original: true\n", encoding="utf-8")
    t1 = sample.trials[0]
    rails = dict(t1.board.rails)
    rails["nic_rail_0"] = cfg.RailEntity(True, "nic_card_0", 0.5, 0.0, 0.0, 0.0)
    bad = cfg.TrialSet(
        sample.limits,
        (cfg.Trial(t1.name, cfg.BoardConfig(t1.board.pose, rails), t1.cables, t1.tasks),),
        sample.home_joint_positions,
        sample.extra,
    )
    with pytest.raises(OutOfRangeError, match=r"nic_rail_0\.entity_pose\.translation"):
        cfg.save_trials(bad, target)
    assert target.read_text(encoding="utf-8") == "original: true\n"
    assert sorted(os.listdir(tmp_path)) == ["trials.yaml"]


# ----------------------------------------------------------------------------------------------------
# Random trials
# ----------------------------------------------------------------------------------------------------
def test_generator_is_deterministic_per_seed() -> None:
    a = cfg.random_trial(np.random.default_rng(7))
    b = cfg.random_trial(np.random.default_rng(7))
    c = cfg.random_trial(np.random.default_rng(8))
    assert a == b
    assert a != c
    assert cfg.random_trial_set(3, 4) == cfg.random_trial_set(3, 4)
    assert cfg.dump_trials(cfg.random_trial_set(3, 4)) == cfg.dump_trials(cfg.random_trial_set(3, 4))


def _check_within_limits(trial: cfg.Trial, limits: cfg.BoardLimits) -> None:
    pose = trial.board.pose
    assert cfg.BOARD_X_RANGE[0] <= pose.x <= cfg.BOARD_X_RANGE[1]
    assert cfg.BOARD_Y_RANGE[0] <= pose.y <= cfg.BOARD_Y_RANGE[1]
    assert cfg.BOARD_YAW_RANGE[0] <= pose.yaw <= cfg.BOARD_YAW_RANGE[1]
    assert (pose.z, pose.roll, pose.pitch) == (cfg.BOARD_Z, 0.0, 0.0)
    rails = trial.board.rails
    assert list(rails) == list(cfg.ALL_RAILS)
    nic = [r for r in cfg.NIC_RAILS if rails[r].present]
    sc = [r for r in cfg.SC_RAILS if rails[r].present]
    assert 1 <= len(nic) <= 5 and 1 <= len(sc) <= 2
    for name, ent in rails.items():
        if not ent.present:
            continue
        lim = limits.for_rail(name)
        assert lim.min_translation <= ent.translation <= lim.max_translation
        assert ent.roll == 0.0 and ent.pitch == 0.0
        if name in cfg.NIC_RAILS:
            assert abs(ent.yaw) <= cfg.NIC_YAW_LIMIT
        else:
            assert ent.yaw == 0.0
    task, cable = trial.task, trial.cable
    assert task.target_module_name in trial.board.present_modules()
    assert task.port_name in cfg.MODULE_PORTS[task.target_module_name]
    assert task.plug_type == task.port_type and task.plug_name == cfg.PLUG_NAMES[task.plug_type]
    assert cable.name == "cable_0" and cable.cable_type == cfg.CABLE_TYPE_FOR_PLUG[task.plug_type]
    assert cable.gripper_offset_xyz == cfg.NOMINAL_GRIPPER_OFFSET[task.plug_type]
    assert (cable.roll, cable.pitch, cable.yaw) == cfg.NOMINAL_CABLE_RPY
    assert task.time_limit == 180.0


def test_generator_stays_within_limits_over_200_seeds() -> None:
    plugs, ports = set(), set()
    for seed in range(200):
        trial = cfg.random_trial(np.random.default_rng(seed))
        _check_within_limits(trial, cfg.ENGINE_SAMPLE_LIMITS)
        plugs.add(trial.task.plug_type)
        ports.add(trial.task.port_name)
    assert plugs == {"sfp", "sc"}
    assert ports == {"sfp_port_0", "sfp_port_1", "sc_port_base"}


@pytest.mark.parametrize("plug", ["sfp", "sc"])
def test_generator_honours_plug_type_and_limits(plug: str) -> None:
    for seed in range(20):
        trial = cfg.random_trial(np.random.default_rng(seed), plug, cfg.ENGINE_FALLBACK_LIMITS, name="t")
        assert trial.name == "t" and trial.task.plug_type == plug
        _check_within_limits(trial, cfg.ENGINE_FALLBACK_LIMITS)
    with pytest.raises(UnknownNameError):
        cfg.random_trial(np.random.default_rng(0), "lc")


@pytest.mark.parametrize(
    "limits", [cfg.ENGINE_SAMPLE_LIMITS, cfg.ENGINE_FALLBACK_LIMITS, cfg.DOCUMENTED_LIMITS]
)
def test_generated_sets_round_trip(limits: cfg.BoardLimits) -> None:
    ts = cfg.random_trial_set(seed=11, n=25, limits=limits)
    assert [t.name for t in ts.trials] == [f"trial_{i}" for i in range(1, 26)]
    assert ts.limits == limits
    assert ts.home_joint_positions == (-0.1597, -1.3542, -1.6648, -1.6933, 1.5710, 1.4110)
    assert "scoring" in ts.extra
    assert cfg.parse_trials(cfg.dump_trials(ts)) == ts
