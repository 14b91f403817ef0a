"""The AIC bridge's ROS-free stand-ins: field parity with the challenge's definitions, rclpy-like message
behaviour, and visibility only inside a run (a real ROS install is not shadowed)."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

from insertkit.aic.messages import InterfaceRegistry
from insertkit.aic.msgparse import parse_definition
from insertkit.aic.standins import visible

REFERENCE = Path(__file__).resolve().parents[2] / "shared" / "reference" / "aic_api"
MSG_DIR = REFERENCE / "msg"
needs_reference = pytest.mark.skipif(not MSG_DIR.is_dir(), reason=f"no reference API at {REFERENCE}")


@pytest.fixture(scope="module")
def registry() -> InterfaceRegistry:
    return InterfaceRegistry()


@needs_reference
@pytest.mark.parametrize("path", sorted(MSG_DIR.glob("*")), ids=lambda p: p.name)
def test_field_parity_with_the_challenge_definitions(registry, path):
    package, _, rest = path.name.partition("__")
    name, _, kind = rest.partition(".")
    want = parse_definition(path.read_text(), package, name, kind)
    got_kind, got = registry.definition(package, name)
    assert got_kind == kind
    assert got.keys() == want.keys()
    for section in want:
        assert got[section].fields == want[section].fields, f"{package}/{name} {section}"
        assert got[section].constants == want[section].constants, f"{package}/{name} {section}"


@needs_reference
def test_every_reference_definition_is_provided(registry):
    names = {p.name.split(".")[0].replace("__", "/") for p in MSG_DIR.glob("*")}
    have = {f"{p}/{n}" for (p, n) in registry._defs}
    assert names <= have


def test_messages_behave_like_rclpy_ones():
    with visible():
        from aic_control_interfaces.msg import MotionUpdate, TargetMode, TrajectoryGenerationMode
        from aic_task_interfaces.action import InsertCable
        from geometry_msgs.msg import Point, Quaternion
        from sensor_msgs.msg import Image

        assert (TargetMode.MODE_UNSPECIFIED, TargetMode.MODE_CARTESIAN, TargetMode.MODE_JOINT) == (0, 1, 2)
        assert TrajectoryGenerationMode.MODE_VELOCITY == 1 and TrajectoryGenerationMode.MODE_POSITION == 2
        assert Quaternion().w == 1.0 and Quaternion().x == 0.0  # the definition's defaults
        m = MotionUpdate(target_stiffness=np.diag([90.0] * 6).flatten())
        assert isinstance(m.target_stiffness, np.ndarray) and m.target_stiffness.shape == (36,)
        assert m.header.frame_id == "" and m.trajectory_generation_mode.mode == 0
        with pytest.raises(AssertionError, match="float"):
            Point(x=1)  # rclpy asserts a float64 field takes a float
        with pytest.raises(AssertionError, match="36"):
            MotionUpdate(target_stiffness=[1.0] * 35)
        with pytest.raises(AssertionError, match="Invalid arguments"):
            Point(w=1.0)
        img = Image(data=bytes(range(6)), height=1, width=2, step=6, encoding="rgb8")
        assert np.frombuffer(img.data, dtype=np.uint8).tolist() == list(range(6))
        goal = InsertCable.Goal()
        assert goal.task.time_limit == 0 and InsertCable.Result().success is False
        assert Point(x=1.0) == Point(x=1.0) and Point(x=1.0) != Point(x=2.0)
        assert MotionUpdate.get_fields_and_field_types()["target_stiffness"] == "float64[36]"


def test_standins_are_gone_after_the_run_and_a_real_install_is_not_shadowed(tmp_path, monkeypatch):
    fake = tmp_path / "rclpy"
    fake.mkdir()
    (fake / "__init__.py").write_text("REAL = True\n")
    (fake / "duration.py").write_text("class Duration:\n    real = True\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    for n in [n for n in sys.modules if n.split(".")[0] == "rclpy"]:
        monkeypatch.delitem(sys.modules, n)
    import rclpy.duration

    assert rclpy.duration.Duration.real
    with visible():
        from rclpy.duration import Duration

        assert not hasattr(Duration, "real") and Duration(seconds=1.5).nanoseconds == 1_500_000_000
        import geometry_msgs.msg  # noqa: F401

    import rclpy.duration as after

    assert after.Duration.real and after is rclpy.duration
    assert "geometry_msgs" not in sys.modules and "geometry_msgs.msg" not in sys.modules


def test_an_unsupported_import_names_the_module_and_what_is_supported():
    with visible(), pytest.raises(ModuleNotFoundError) as info:
        import rclpy.node  # noqa: F401
    message = str(info.value)
    assert "'rclpy.node'" in message and "rclpy.duration" in message and "\n" not in message


def test_time_and_duration_arithmetic():
    with visible():
        from rclpy.duration import Duration
        from rclpy.time import Time

        a, b = Time(seconds=2.0), Time(seconds=3.25)
        assert b - a == Duration(seconds=1.25) and (b - a) < Duration(seconds=2)
        assert (a + Duration(nanoseconds=5)).nanoseconds == 2_000_000_005
        msg = b.to_msg()
        assert (msg.sec, msg.nanosec) == (3, 250_000_000)


def test_camera_info_carries_each_distortion_model_in_ros_order():
    from insertkit.aic.convert import camera_info_msg
    from insertkit.calib.camera import CameraModel

    with visible():
        from builtin_interfaces.msg import Time

        for dist, model in (
            ((0.1, -0.2, 1e-3, 2e-3), "plumb_bob"),
            ((0.1, -0.2, 1e-3, 2e-3, 0.05), "plumb_bob"),
            ((0.1, -0.2, 1e-3, 2e-3, 0.05, 0.01, 0.02, 0.03), "rational_polynomial"),
        ):
            cam = CameraModel("center", 640, 480, 500.0, 500.0, 320.0, 240.0, dist=dist)
            info = camera_info_msg(cam, Time(), "center_camera")
            assert info.distortion_model == model
            n = 8 if model == "rational_polynomial" else 5
            assert list(info.d) == pytest.approx([*dist, *[0.0] * (n - len(dist))])
