"""The global observer's view as the stage classifier reads it: the fixed side camera
(`sim.world.GLOBAL_CAMERA`) rendered at `size` px, or, with `zoom` > 1, rendered at `zoom * size` px and
cropped `size` x `size` around where the plug tip is expected (the TCP moved `lookahead` along its axis). At 224 px the whole board range spans the image
(about 2 mm a pixel at the board), while the stages differ by millimetres; the crop keeps the plug and the
port mouth in view at `zoom` times the detail. The crop's centre comes from deploy inputs only: the
measured TCP position and the camera's pose and field of view (a real cell's global-camera calibration;
here the model's camera)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from insertkit.sim.world import GLOBAL_CAMERA
from insertkit.transforms import quat_wxyz_to_rot


@dataclass(frozen=True)
class GlobalView:
    size: int = 224  # px, what the trunk reads
    zoom: int = 1  # render at zoom * size and crop around the TCP (1: the whole view)
    lookahead: float = 0.05  # m along the TCP's z (the tool axis) to the crop's centre: about the plug tip

    @property
    def render_size(self) -> int:
        return int(self.size * self.zoom)


def project(model, data, point: ArrayLike, size: int, camera: str = GLOBAL_CAMERA) -> tuple[float, float]:
    """Pixel (u right, v down) of a world point in a square `size` px render of `camera` (MuJoCo cameras
    look along -z with y up)."""
    cam = model.camera(camera).id
    R, p = data.cam_xmat[cam].reshape(3, 3), data.cam_xpos[cam]
    x, y, z = R.T @ (np.asarray(point, float) - p)
    f = 0.5 * size / np.tan(np.radians(model.cam_fovy[cam]) / 2)
    return size / 2 + f * x / -z, size / 2 - f * y / -z


def crop_around(image: NDArray[np.uint8], u: float, v: float, size: int) -> NDArray[np.uint8]:
    """The `size` x `size` window of `image` centred at (u, v), shifted to stay inside it."""
    h, w = image.shape[:2]
    top = int(np.clip(round(v - size / 2), 0, h - size))
    left = int(np.clip(round(u - size / 2), 0, w - size))
    return image[top : top + size, left : left + size]


def render_global(cell, tcp_pose: ArrayLike, view: GlobalView) -> NDArray[np.uint8]:
    """The classifier's (size, size, 3) view of a live cell, the TCP at `tcp_pose` (the observation's
    measured world xyz + quaternion wxyz)."""
    n = view.render_size
    image = cell.render(GLOBAL_CAMERA, n, n)
    if view.zoom == 1:
        return image
    pose = np.asarray(tcp_pose, float)
    centre = pose[:3] + view.lookahead * quat_wxyz_to_rot(pose[3:])[:, 2]
    u, v = project(cell.model, cell.data, centre, n)
    return crop_around(image, u, v, view.size)


__all__ = ["GlobalView", "crop_around", "project", "render_global"]
