"""The vision plug-pose estimate: fitted to rendered wrist images, it lands far closer to the true grasp
than the configured one, for both plug types, and the edge model's pieces behave."""

import numpy as np
import pytest

from insertkit.episodes.estimators import VisionPlugPose, gripper_occluders
from insertkit.geometry_ctrl.inhand import convex_part, plug_model, visible_samples
from insertkit.sim.workcell import Workcell
from insertkit.transforms import inv, so3_log


def _errors(T, truth):
    d = inv(truth) @ T
    return np.linalg.norm(d[:3, 3]), np.linalg.norm(so3_log(d[:3, :3]))


@pytest.mark.parametrize("index", [0, 2])  # SFP and SC trials of the engine's sample
def test_vision_fit_beats_the_nominal_grasp(sample_trials, index):
    cell = Workcell(sample_trials.trials[index], seed=17)
    fit = VisionPlugPose().fit(cell)
    pos0, rot0 = _errors(cell.tcp_T_tip_nominal, cell.tcp_T_tip_true)
    pos, rot = _errors(fit.tcp_T_tip, cell.tcp_T_tip_true)
    assert fit.converged and fit.residual_px < 1.0 and fit.samples > 300
    assert pos0 > 1e-3  # the eval grasp noise is millimetres
    assert pos < 0.5e-3 and rot < np.deg2rad(1.0)
    assert pos < 0.3 * pos0 and (rot < rot0 or rot < np.deg2rad(0.3))
    cell.close()


def test_edge_model_of_a_box():
    v = np.array([[x, y, z] for x in (0, 1) for y in (0, 2) for z in (0, 3)], float)
    part = convex_part("box", v)
    assert len(part.edges) == 12 and len(part.normals) == 6  # coplanar triangles merged into faces
    for plug, n in (("sfp", 2), ("sc", 4)):
        assert len(plug_model(plug)) == n


def test_occluders_hide_samples(sample_trials):
    cell = Workcell(sample_trials.trials[0], seed=1)
    parts = plug_model("sfp")
    cam = cell.spec.cameras["center"]
    free = visible_samples(parts, [], cell.tcp_T_tip_true, cam)
    hidden = visible_samples(parts, gripper_occluders(cell), cell.tcp_T_tip_true, cam)
    assert 0 < len(hidden) < len(free)
    cell.close()
