"""What the bridge publishes and feeds back as the challenge does: the node's clock (sim time since the
simulator launched), the gripper's joint in `joint_states`, the wrist wrench's sign and how
aic_controller feeds it back. The real cell (the sample's first trial), no policy needed."""

from __future__ import annotations

import numpy as np
import pytest

from insertkit.aic.bridge import ENGINE_WAITS_S, BridgeOptions, CellBridge, GoalCanceled
from insertkit.aic.convert import GRIPPER_JOINT
from insertkit.aic.messages import InterfaceRegistry
from insertkit.aic.standins import visible
from insertkit.geometry_ctrl.aic_controller import AicController, CartesianCommand, Trajectory
from insertkit.sim.workcell import CONTROL_DT, Workcell
from insertkit.sim.world import WorldOptions


@pytest.fixture(scope="module")
def cell(sample_trials):
    c = Workcell(sample_trials.trials[0], seed=0, options=WorldOptions(camera_scale=0.1))
    yield c
    c.close()


def bridge(cell, **options) -> CellBridge:
    return CellBridge(cell, BridgeOptions(**options), lambda level, msg: None)


def stamp_s(stamp) -> float:
    return stamp.sec + stamp.nanosec * 1e-9


def test_the_clock_reads_sim_time_since_launch_and_the_limit_counts_from_the_goal(cell):
    # The engine's settle wait (all |joint velocity| < 1e-3) would end at once here: no sim time for it.
    assert cell.time == 0.0 and np.max(np.abs(cell.data.qvel[:6])) < 1e-3
    with visible(InterfaceRegistry()):
        b = bridge(cell)
        at_goal = ENGINE_WAITS_S + cell.t0  # the engine's sim-time waits plus the cell's own settle
        assert b.now() == pytest.approx(at_goal + cell.time)
        assert stamp_s(b.observation().center_image.header.stamp) == pytest.approx(at_goal + cell.time)
        b = bridge(cell, clock_at_goal_s=37.25, time_limit_s=cell.time + 0.2)
        assert b.now() == pytest.approx(37.25 + cell.time)
        with pytest.raises(GoalCanceled):  # 0.2 s after the goal, whatever the clock reads
            b.advance(0.5)
        assert b.elapsed() == pytest.approx(cell.time) and b.now() - b.elapsed() == pytest.approx(37.25)


def test_joint_states_carry_the_gripper_joint_after_the_arm(cell):
    with visible(InterfaceRegistry()):
        js = bridge(cell).observation().joint_states
    assert len(js.name) == len(js.position) == len(js.velocity) == 7
    assert js.name[-1] == GRIPPER_JOINT and js.name[0] == "shoulder_pan_joint"
    assert cell.trial.cable.cable_type == "sfp_sc_cable" and js.position[-1] == 0.0073  # the launch's value
    assert np.allclose(js.position[:6], cell.data.qpos[:6])


def test_the_wrist_wrench_reads_what_the_tool_applies_to_the_sensor(cell):
    """Gazebo's default (child_to_parent): at rest, pointing down, the hand's weight pulls the sensor along
    +z of ati/tool_link (its z points down), and the engine's tare holds that same load."""
    with visible(InterfaceRegistry()):
        obs = bridge(cell).observation()
    assert cell.world_T_tcp()[2, 2] < -0.99  # the tool points down at home
    raw, tare = obs.wrist_wrench.wrench.force, obs.controller_state.fts_tare_offset.wrench.force
    assert obs.wrist_wrench.header.frame_id == "ati/tool_link"
    assert raw.z > 8.0 and abs(raw.z - tare.z) < 1.5  # ~1.3 kg of hand, plug and sensor half


def test_wrench_feedback_adds_the_sensed_wrench_as_aic_controller_does(cell):
    """total = W_ff + G (W_ff - sensed): a contact pushing the tool up (-z in the TCP's axes, read as it is
    published) with G = 0.5 makes the controller push 0.5 of it down."""
    c = AicController(cell.kin, CONTROL_DT)
    q = cell.home_q.copy()
    c.hold(q)
    gains = [0.0, 0.0, 0.5, 0.0, 0.0, 0.0]
    c.command_cartesian(CartesianCommand(Trajectory.POSITION, c.base_T_ref.copy(), feedback_gains=gains))
    R = cell.kin.fk(q)[:3, :3]
    c.torque(q, np.zeros(6), np.zeros(6))
    assert np.allclose(R.T @ c.last_wrench[:3], 0.0, atol=1e-9)  # at the target, nothing sensed
    c.torque(q, np.zeros(6), np.array([0.0, 0.0, -4.0, 0.0, 0.0, 0.0]))
    assert np.allclose(R.T @ c.last_wrench[:3], [0.0, 0.0, 2.0], atol=1e-6)
