"""The MuJoCo workcell against the reference's computed geometry, and its kinematics against MuJoCo."""

import mujoco
import numpy as np
import pytest

from insertkit.sim.workcell import SimulationUnstableError, Workcell
from insertkit.sim.world import WORLD_T_ROBOT_BASE
from insertkit.transforms import inv, make_T, rpy_to_rot


@pytest.fixture(scope="module")
def cell(sample_trials):
    return Workcell(sample_trials.trials[0], seed=0, grasp_noise=False)


def test_home_tcp_matches_reference(cell):
    # reference: TCP at home is world (0.1715, 0.0054, 1.469), pointing straight down
    T = cell.world_T_tcp()
    assert np.allclose(T[:3, 3], (0.1715, 0.0054, 1.469), atol=1.5e-3)
    assert np.allclose(T[:3, 2], (0, 0, -1), atol=1e-3)


def test_sample_port_positions_match_reference(sample_trials):
    # reference (computed): trial 1 port (0.1845, -0.0126, 1.2735); trial 3 SC port (0.289, -0.088, 1.1545)
    p1 = Workcell(sample_trials.trials[0], seed=0).port().world_T_port[:3, 3]
    p3 = Workcell(sample_trials.trials[2], seed=0).port().world_T_port[:3, 3]
    assert np.allclose(p1, (0.1845, -0.0126, 1.2735), atol=5e-4)
    assert np.allclose(p3, (0.289, -0.088, 1.1545), atol=1e-3)


def test_initial_tip_to_port_distance_matches_reference(sample_trials):
    # reference: 0.143 m (trial 1) and 0.330 m (trial 3)
    for trial, d0 in ((sample_trials.trials[0], 0.143), (sample_trials.trials[2], 0.330)):
        c = Workcell(trial, seed=0, grasp_noise=False)
        d = np.linalg.norm(c.world_T_tip()[:3, 3] - c.port().world_T_port[:3, 3])
        assert d == pytest.approx(d0, abs=1.5e-3)


def test_pinocchio_matches_mujoco_kinematics_and_gravity(cell):
    rng = np.random.default_rng(3)
    m, d = cell.model, mujoco.MjData(cell.model)
    site = m.site("tcp").id
    for _ in range(5):
        q = cell.home_q + rng.uniform(-0.5, 0.5, 6)
        d.qpos[:6], d.qvel[:] = q, 0.0
        mujoco.mj_forward(m, d)
        T = WORLD_T_ROBOT_BASE @ cell.kin.fk(q)
        assert np.allclose(T[:3, 3], d.site_xpos[site], atol=1e-9)
        assert np.allclose(T[:3, :3], d.site_xmat[site].reshape(3, 3), atol=1e-9)
        jp, jr = np.zeros((3, m.nv)), np.zeros((3, m.nv))
        mujoco.mj_jacSite(m, d, jp, jr, site)
        J = cell.kin.jacobian(q)
        R = WORLD_T_ROBOT_BASE[:3, :3]
        assert np.allclose(R @ J[:3], jp[:, :6], atol=1e-9)
        assert np.allclose(R @ J[3:], jr[:, :6], atol=1e-9)
        # gravity compensation carries the F/T, gripper and plug payload exactly
        assert np.allclose(cell.kin.gravity(q), d.qfrc_bias[:6], atol=1e-6)


def test_hold_still_and_tared_ft_near_zero(sample_trials):
    c = Workcell(sample_trials.trials[0], seed=1)
    p0 = c.world_T_tcp()[:3, 3].copy()
    c.run(1.0)
    assert np.linalg.norm(c.world_T_tcp()[:3, 3] - p0) < 1e-4
    f = np.array(c.trace.force)
    assert np.abs(f.mean(0)).max() < 0.2  # tared: noise only (sigma 0.2 N)
    assert 0.1 < f[:, 0].std() < 0.3


def test_same_seed_same_trajectory(sample_trials):
    from insertkit.geometry_ctrl.teacher import PrivilegedTeacher

    runs = []
    for _ in range(2):
        c = Workcell(sample_trials.trials[0], seed=7)
        PrivilegedTeacher().insert(c)
        runs.append((c.trace.arrays(), c.event))
    (a, ev_a), (b, ev_b) = runs
    assert ev_a == ev_b
    for key in a:
        assert np.array_equal(a[key], b[key]), key
    c = Workcell(sample_trials.trials[0], seed=8)
    assert not np.allclose(c.tcp_T_tip_true, Workcell(sample_trials.trials[0], seed=7).tcp_T_tip_true)


def test_unstable_step_aborts_with_reason(sample_trials):
    c = Workcell(sample_trials.trials[0], seed=0)
    c.data.qvel[0] = np.nan
    with pytest.raises(SimulationUnstableError, match=r"BADQVEL|BADQACC|BADQPOS"):
        c.run(0.01)


def test_offlimit_contact_classification(sample_trials):
    """A finger inside the board is an off-limit contact; the plug touching it is not."""
    c = Workcell(sample_trials.trials[0], seed=0, grasp_noise=False)
    board = sample_trials.trials[0].board.pose.to_matrix()
    target = c.world_T_tcp()
    target[:3, 3] = (board @ np.array([0.10, 0.0, 0.010, 1.0]))[:3]  # 2 mm below the board top
    c.data.qpos[:6] = c.kin.ik(inv(WORLD_T_ROBOT_BASE) @ target, c.home_q)
    mujoco.mj_forward(c.model, c.data)
    c.offlimit_contacts.clear()
    c._check_offlimit(0.0)
    pairs = {(a, b) for _, a, b in c.offlimit_contacts}
    assert any(a.startswith("gripper/finger") or b.startswith("gripper/finger") for a, b in pairs), pairs
    assert not any(a.startswith("plug/") or b.startswith("plug/") for a, b in pairs)


@pytest.mark.parametrize("index", [0, 2])  # an SFP and the SC trial
def test_tip_pose_accessors_agree_with_the_kinematics(sample_trials, index):
    """`world_T_tip` (MuJoCo's plug body) and `tip_in_port` against an independent chain: the arm put by
    IK where the grasp the cell was built with (noisy) puts the tip at a known offset in the port frame
    (tilted and off-axis, so a wrong order or world axes would show); pinocchio's TCP times that grasp
    is the tip, and the tip in the port frame is the offset. 1e-7: the MJCF text rounds the grasp."""
    c = Workcell(sample_trials.trials[index], seed=0)
    port_T_tip = make_T(rpy_to_rot(0.05, -0.03, 0.4), [0.002, -0.001, -0.02])
    world_T_tcp = c.port().world_T_port @ port_T_tip @ inv(c.tcp_T_tip_true)
    q = c.kin.ik(inv(WORLD_T_ROBOT_BASE) @ world_T_tcp, c.home_q)
    c.place_arm(q)
    assert np.allclose(c.world_T_tip(), WORLD_T_ROBOT_BASE @ c.kin.fk(q) @ c.tcp_T_tip_true, atol=1e-7)
    assert np.allclose(c.tip_in_port(), port_T_tip, atol=1e-7)
    c.close()
