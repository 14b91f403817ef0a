"""Rendered wrist views agree with the camera models the rest of insertkit uses."""

import numpy as np
import pytest

from insertkit.sim.workcell import Workcell
from insertkit.sim.world import WorldOptions
from insertkit.transforms import inv, transform_points


@pytest.fixture(scope="module")
def cell(sample_trials):
    c = Workcell(sample_trials.trials[0], seed=0, options=WorldOptions(camera_scale=0.25))
    yield c
    c.close()


def test_three_views_and_sizes(cell):
    for name in ("left", "center", "right"):
        img = cell.render(name)
        cam = cell.spec.cameras[name]
        assert img.shape == (cam.height, cam.width, 3) == (256, 288, 3)
        assert img.dtype == np.uint8 and img.std() > 5  # not blank


def test_rendered_depth_backprojects_onto_the_plug(cell):
    """Pixels the renderer labels as the SFP module body, back-projected with the nominal camera model and
    their rendered depth, land on that box: intrinsics, extrinsics and pixel convention all agree."""
    import mujoco

    geom = cell.model.geom("plug/body").id
    half = cell.model.geom_size[geom]
    world_T_tcp = cell.world_T_tcp()
    checked = 0
    for name, cam in cell.spec.cameras.items():
        r = mujoco.Renderer(cell.model, cam.height, cam.width)
        opt = mujoco.MjvOption()
        opt.geomgroup[:] = [1, 1, 0, 0, 0, 0]
        r.enable_segmentation_rendering()
        r.update_scene(cell.data, camera=name, scene_option=opt)
        seg = r.render()[..., 0]
        r.close()
        vs, us = np.nonzero(seg == geom)
        if len(us) < 20:
            continue
        depth = cell.render(name, depth=True)[vs, us]
        rays = np.linalg.solve(cam.K, np.stack([us, vs, np.ones_like(us)]).astype(float)).T
        cam_pts = rays * depth[:, None]
        world_pts = transform_points(world_T_tcp @ cam.tool_T_cam, cam_pts)
        g_T_world = inv(
            np.block(
                [
                    [cell.data.geom_xmat[geom].reshape(3, 3), cell.data.geom_xpos[geom][:, None]],
                    [np.zeros((1, 3)), np.ones((1, 1))],
                ]
            )
        )
        local = transform_points(g_T_world, world_pts)
        # inside the box up to ~half a pixel at this range (0.25 scale: ~1 mm per pixel at 0.28 m)
        excess = np.max(np.abs(local) - half, axis=1)
        assert np.percentile(excess, 95) < 0.0008, name
        checked += 1
    assert checked >= 2


def test_reference_projection_of_port_and_tip_at_home(sample_trials):
    """Reference (computed): at home the centre camera sees the SFP tip near pixel (576, 624), 0.275 m
    deep, and the trial-1 port entrance near (533, 519), 0.37 m deep, at full resolution."""
    c = Workcell(sample_trials.trials[0], seed=0, grasp_noise=False)
    cam = c.spec.cameras["center"]
    cam_T_world = inv(c.world_T_tcp() @ cam.tool_T_cam)
    mouth = c.port().world_T_port @ np.array([0, 0, -c.entrance_depth(), 1.0])
    for p, uv, depth in ((c.world_T_tip()[:, 3], (576, 624), 0.275), (mouth, (533, 519), 0.37)):
        q = (cam_T_world @ p)[:3]
        assert np.allclose(cam.project(q[None])[0], uv, atol=12)
        assert q[2] == pytest.approx(depth, abs=0.01)


def test_nominal_camera_has_square_pixels_at_any_scale():
    """MuJoCo renders fx = fy from the height; an aspect-changing rounding (scale 0.3: 346 x 307) must not
    change that."""
    from insertkit.calib.camera import nominal_camera

    cam = nominal_camera("center", 0.3)
    assert (cam.width, cam.height) == (346, 307)
    assert cam.fx == cam.fy == (307 / 2) / np.tan(np.deg2rad(44.982) / 2)
    assert (cam.cx, cam.cy) == (172.5, 153.0)


@pytest.mark.parametrize(
    "module",
    ["insertkit.sim.workcell", "insertkit.tracker.synth.scenes", "insertkit.lastmile.training.demos"],
)
def test_mujoco_is_first_imported_with_the_headless_backend_chosen(module):
    """MuJoCo reads MUJOCO_GL once, at its first import; `insertkit.sim` sets it (the one place), so the
    first import from any module that renders sees it, with the variable unset in the environment."""
    import os
    import subprocess
    import sys

    code = (
        "import importlib, os, sys\n"
        "seen = []\n"
        "class Spy:\n"
        "    def find_spec(self, name, path=None, target=None):\n"
        "        if name == 'mujoco' and not seen:\n"
        "            seen.append(os.environ.get('MUJOCO_GL'))\n"
        "        return None\n"
        "sys.meta_path.insert(0, Spy())\n"
        f"importlib.import_module({module!r})\n"
        "print(seen)\n"
    )
    env = {k: v for k, v in os.environ.items() if k != "MUJOCO_GL"}
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip().splitlines()[-1] == "['egl']"
