"""The challenge's controller modes in the cell (geometry_ctrl/aic_controller.py, joint_impedance.py):
its limits, and policies that use the joint and velocity modes through `insertkit aic run`'s bridge."""

from __future__ import annotations

import numpy as np
import pytest

from insertkit.geometry_ctrl.aic_controller import (
    MAX_ANGULAR_VELOCITY,
    MAX_FEEDBACK_GAIN,
    AicController,
    CartesianCommand,
    TargetMode,
    Trajectory,
    clamp_twist,
    integrate_pose,
)
from insertkit.geometry_ctrl.joint_impedance import JointImpedance, JointTarget
from insertkit.sim.workcell import CONTROL_DT, Workcell
from insertkit.transforms import so3_log
from tests.test_aic_run import run


@pytest.fixture(scope="module")
def cell(sample_trials):
    c = Workcell(sample_trials.trials[0], seed=0)
    yield c
    c.close()


def test_twist_clamp_and_reference_integration():
    assert clamp_twist(np.array([1.0, -1.0, 0.1, 5.0, 0.0, -5.0])).tolist() == [
        0.25,
        -0.25,
        0.1,
        2.0,
        0.0,
        -2.0,
    ]
    T = integrate_pose(np.eye(4), np.array([0.1, 0, 0, 0, 0, MAX_ANGULAR_VELOCITY]), 0.5, in_tcp=False)
    assert np.allclose(T[:3, 3], [0.05, 0, 0]) and np.isclose(so3_log(T[:3, :3])[2], 1.0)
    R = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])  # the reference turned 90 deg
    start = np.eye(4)
    start[:3, :3] = R
    T = integrate_pose(start, np.array([0.1, 0, 0, 0, 0, 0]), 1.0, in_tcp=True)
    assert np.allclose(T[:3, 3], [0.0, 0.1, 0.0])  # its own x is base y


def test_feedforward_wrench_is_clamped_and_rate_limited_and_the_wrench_capped(cell):
    c = AicController(cell.kin, CONTROL_DT)
    q, dq = cell.home_q.copy(), np.zeros(6)
    c.hold(q)
    cmd = CartesianCommand(Trajectory.POSITION, c.base_T_ref.copy(), feedforward=[100.0, 0, 0, 0, 0, -9.0])
    c.command_cartesian(cmd)
    c.torque(q, dq, np.zeros(6))
    assert np.allclose(c.feedforward_wrench, [1.0, 0, 0, 0, 0, -0.05])  # 500 N/s and 25 N m/s for 2 ms
    for _ in range(200):
        c.torque(q, dq, np.zeros(6))
    assert np.allclose(c.feedforward_wrench, [40.0, 0, 0, 0, 0, -5.0])  # clamped to 40 N / 5 N m
    assert np.max(np.abs(c.last_wrench)) <= 10.0 + 1e-12  # the 10 N / 10 N m per-axis cap
    gains = CartesianCommand(Trajectory.POSITION, c.base_T_ref.copy(), feedback_gains=[2.0, -1, 0.5, 0, 0, 0])
    assert gains.feedback_gains.tolist() == [MAX_FEEDBACK_GAIN, 0.0, 0.5, 0.0, 0.0, 0.0]
    with pytest.raises(ValueError, match="target_stiffness"):
        CartesianCommand(Trajectory.POSITION, c.base_T_ref.copy(), stiffness=np.zeros(35))


def test_joint_feedforward_steps_at_most_one_newton_metre_per_cycle(cell):
    law = JointImpedance(cell.kin)
    q = cell.home_q.copy()
    target = JointTarget(q.copy(), feedforward=np.array([100.0, 0, 0, 0, 0, -100.0]))
    law.torque(q, np.zeros(6), target)
    assert law.feedforward_torque.tolist() == [1.0, 0, 0, 0, 0, -1.0]
    for _ in range(100):
        law.torque(q, np.zeros(6), target)
    assert law.feedforward_torque.tolist() == [40.0, 0, 0, 0, 0, -6.0]
    with pytest.raises(ValueError, match="6 finite"):
        JointTarget(np.zeros(5))


def test_mode_switch_holds_the_current_state(cell):
    c = AicController(cell.kin, CONTROL_DT)
    q = cell.home_q.copy()
    c.hold(q)
    c.set_mode(TargetMode.JOINT, q)
    assert c.mode == TargetMode.JOINT and np.allclose(c.joint.q, q)
    tau = c.torque(q, np.zeros(6), np.zeros(6))
    assert np.allclose(tau, cell.kin.gravity(q))  # at the target, at rest: gravity only


def test_joint_mode_through_the_bridge_counts_force_and_contact_penalties(sample_trials):
    rec, diag = run(sample_trials.trials[0], "aic_probes.JointPress", time_limit_s=5.0)
    said = diag["bridge"]["feedback"]
    assert said[0] == "mode 2"  # ControllerState.target_mode after the node switched it
    assert any(m == "Setting joint mode..." for _, _, m in diag["log"])
    assert rec.score["contact_penalty"] == -24.0 and rec.offlimit_contacts  # the fingers hit the board
    assert rec.score["force_penalty"] == -12.0 and rec.score["force_time_above_s"] > 1.0


def test_velocity_mode_through_the_bridge_is_clamped(sample_trials):
    _, diag = run(sample_trials.trials[0], "aic_probes.VelocityProbe", time_limit_s=2.0)
    moved, mode = diag["bridge"]["feedback"][0].split()
    assert abs(float(moved) - 0.25 * 0.4) < 0.25 * 0.004 and mode == "1"  # 1 m/s asked, 0.25 m/s run


def test_commands_the_controller_drops_or_ignores():
    from insertkit.aic import convert
    from insertkit.aic.standins import visible

    with visible():
        from aic_control_interfaces.msg import JointMotionUpdate, MotionUpdate, TrajectoryGenerationMode
        from geometry_msgs.msg import Pose
        from std_msgs.msg import Header
        from trajectory_msgs.msg import JointTrajectoryPoint

        def update(frame: str, mode: int, sec: int = 1) -> MotionUpdate:
            header = Header(frame_id=frame)
            header.stamp.sec = sec
            return MotionUpdate(
                header=header, pose=Pose(), trajectory_generation_mode=TrajectoryGenerationMode(mode=mode)
            )

        here = np.eye(4)
        assert convert.cartesian_command(update("base_link", 0), lambda: here, None) is None  # UNSPECIFIED
        with pytest.raises(ValueError, match="frame_id"):
            convert.cartesian_command(update("world", 2), lambda: here, None)
        offset = convert.cartesian_command(update("gripper/tcp", 2), lambda: here, None)
        assert offset is not None and np.allclose(offset.base_T_target, here)
        assert convert.cartesian_command(update("gripper/tcp", 2), lambda: here, (1, 0)) is None  # same stamp
        bad = JointMotionUpdate(target_state=JointTrajectoryPoint(positions=[0.0] * 5))
        with pytest.raises(ValueError, match="6 joints"):
            convert.joint_target(bad)
        ok = convert.joint_target(JointMotionUpdate(target_state=JointTrajectoryPoint(positions=[0.1] * 6)))
        assert ok.stiffness.tolist() == [100.0, 100.0, 100.0, 50.0, 50.0, 50.0]  # the controller's defaults


def test_an_unreachable_target_is_dropped_after_two_seconds(cell):
    c = AicController(cell.kin, CONTROL_DT)
    q = cell.home_q.copy()
    c.hold(q)
    far = c.base_T_ref.copy()
    far[2, 3] -= 0.5  # half a metre into the table: the error stays, unchanged (the arm held still here)
    c.command_cartesian(CartesianCommand(Trajectory.POSITION, far))
    for _ in range(int(2.0 / CONTROL_DT)):
        c.torque(q, np.zeros(6), np.zeros(6))
    assert c.dropped_targets == 0 and np.allclose(c.base_T_ref, far)
    for _ in range(5):
        c.torque(q, np.zeros(6), np.zeros(6))
    assert c.dropped_targets == 1 and np.allclose(c.base_T_ref, cell.kin.fk(q))
