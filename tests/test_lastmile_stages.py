"""The global observer camera in the real workcell and the stage labels from the privileged state."""

import itertools

import numpy as np

from insertkit.board.config import random_trial
from insertkit.board.limits import BOARD_X_RANGE, BOARD_Y_RANGE, BOARD_Z
from insertkit.lastmile.training.scenarios import scenario_start
from insertkit.lastmile.training.stages import STAGES, StageConfig, stage_label
from insertkit.sim.world import GLOBAL_CAMERA
from insertkit.transforms import translation


def _pixel(model, data, point, width, height):
    """Project a world point with the MuJoCo camera (looks along -z, y up)."""
    cam = model.camera(GLOBAL_CAMERA).id
    R, p = data.cam_xmat[cam].reshape(3, 3), data.cam_xpos[cam]
    x, y, z = R.T @ (np.asarray(point) - p)
    f = 0.5 * height / np.tan(np.radians(model.cam_fovy[cam]) / 2)
    return width / 2 + f * x / -z, height / 2 - f * y / -z, -z


def test_the_cells_global_camera_is_its_configured_calibration():
    # The calibration a deployed view crops with (`calib.global_camera.SIDE_CAMERA`) is the camera the
    # simulator renders: the same pose and projection, to rounding.
    from insertkit.calib.global_camera import SIDE_CAMERA
    from insertkit.sim.workcell import Workcell

    cell = Workcell(random_trial(np.random.default_rng(4), "sfp"), 0)
    cam = cell.model.camera(GLOBAL_CAMERA).id
    T = SIDE_CAMERA.world_T_cam
    assert np.allclose(T[:3, :3], cell.data.cam_xmat[cam].reshape(3, 3), atol=1e-6)
    assert np.allclose(T[:3, 3], cell.data.cam_xpos[cam], atol=1e-9)
    point = (0.2, -0.1, BOARD_Z)
    u, v, _ = _pixel(cell.model, cell.data, point, 224, 224)
    assert np.allclose(SIDE_CAMERA.project(point, 224), (u, v), atol=1e-3)


def test_the_global_camera_sees_every_board_position_from_the_side():
    from insertkit.sim.workcell import Workcell

    cell = Workcell(random_trial(np.random.default_rng(4), "sfp"), 0)
    w, h = 80, 60
    for x in BOARD_X_RANGE:  # the board range's corners, on the table
        for y in BOARD_Y_RANGE:
            u, v, depth = _pixel(cell.model, cell.data, (x, y, BOARD_Z), w, h)
            assert 0.1 * w < u < 0.9 * w and 0.1 * h < v < 0.9 * h and depth > 0.2
    img = cell.render(GLOBAL_CAMERA, w, h)
    assert img.shape == (h, w, 3) and img.std() > 10  # a rendered scene, not one colour
    cell.close()


def test_stage_labels_follow_the_descent_and_label_an_s1_start_search():
    from insertkit.sim.env import LastMileConfig, LastMileEnv

    E = 0.0156
    cfg = StageConfig()
    assert stage_label(translation(0, 0, -E - 0.02), E, cfg) == "approach"
    assert stage_label(translation(0, 0, -E - 0.002), E, cfg) == "align"
    assert stage_label(translation(0.002, 0, -E), E, cfg) == "search"
    assert stage_label(translation(0.0001, 0, -E), E, cfg) == "insert"
    assert stage_label(translation(0, 0, -E + 0.004), E, cfg) == "insert"
    env = LastMileEnv(LastMileConfig(image_size=16, handoff=0.01))
    env.reset(seed=0, options={"start": scenario_start("s1", np.random.default_rng(0))})
    assert stage_label(env.cell.tip_in_port(), env.cell.entrance_depth()) == "search"
    env.reset(seed=1)
    cell = env.cell
    labels = [stage_label(cell.tip_in_port(), cell.entrance_depth())]
    for _ in range(24):  # 1 mm per step along the TCP z, the plug's axis: from 1 cm before the mouth
        env.step(np.array([0, 0, 0.5, 0, 0, 0]))
        labels.append(stage_label(cell.tip_in_port(), cell.entrance_depth()))
    env.close()
    # Approach, then align, then at the mouth: in (on the axis) or on the face beside it (the handoff's
    # lateral error), never back to an earlier stage.
    order = [STAGES.index(s) for s in labels]
    assert labels[0] == "approach" and "align" in labels and labels[-1] in ("search", "insert"), labels
    assert all(b >= a or {a, b} == {2, 3} for a, b in itertools.pairwise(order))
