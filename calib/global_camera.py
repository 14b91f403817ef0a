"""The cell's fixed global camera (HIL-SERL's third camera: a side view of the board range) and the view a
stage classifier and a learned last mile read of it.

`SIDE_CAMERA` is the camera's calibration as a real cell would configure it once: its world pose (MuJoCo's
camera convention, looking along -z with y up) and vertical field of view. The simulated workcell places
its `global` camera from it (`sim.world`), so the two cannot drift apart.

`GlobalView` is what is read: the camera rendered at `size` px or, with `zoom` > 1, rendered at
`zoom * size` px and cropped `size` x `size` around where the plug tip is expected (the measured TCP moved
`lookahead` along its axis). At 224 px the whole board range spans the image (about 2 mm a pixel at the
board) while the last mile's stages differ by millimetres; the crop keeps the plug and the port mouth in
view at `zoom` times the detail. Everything here reads deploy inputs: the measured TCP pose, the camera's
calibration and `cell.render` (a RobotIO member).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, TypedDict

import numpy as np
from numpy.typing import ArrayLike, NDArray

from insertkit.transforms import Mat4, make_T, quat_wxyz_to_rot

if TYPE_CHECKING:
    from insertkit.api import RobotIO


class CameraAttrs(TypedDict):
    """The MJCF <camera> attributes `FixedCamera.mjcf_attributes` gives."""

    name: str
    pos: str
    xyaxes: str
    fovy: str


@dataclass(frozen=True)
class FixedCamera:
    """A camera fixed in the cell: `position` (m, world), `xyaxes` (its image x, right, and y, up, axes in
    world coordinates; MuJoCo's camera attribute) and `fovy_deg`."""

    name: str
    position: tuple[float, float, float]
    xyaxes: tuple[float, float, float, float, float, float]
    fovy_deg: float

    @property
    def world_T_cam(self) -> Mat4:
        """The camera frame in the world (x right, y up, looking along -z), orthonormalised as MuJoCo does."""
        x = np.asarray(self.xyaxes[:3], float)
        x = x / np.linalg.norm(x)
        y = np.asarray(self.xyaxes[3:], float)
        y = y - (y @ x) * x
        y = y / np.linalg.norm(y)
        return make_T(np.column_stack([x, y, np.cross(x, y)]), self.position)

    def project(self, world_point: ArrayLike, size: int) -> tuple[float, float]:
        """Pixel (u right, v down) of a world point in a square `size` px render."""
        T = self.world_T_cam
        x, y, z = T[:3, :3].T @ (np.asarray(world_point, float) - T[:3, 3])
        f = 0.5 * size / np.tan(np.radians(self.fovy_deg) / 2)
        return size / 2 + f * x / -z, size / 2 - f * y / -z

    def mjcf_attributes(self) -> CameraAttrs:
        """The MJCF <camera> attributes that place it (`sim.world`)."""
        return {
            "name": self.name,
            "pos": " ".join(f"{v:g}" for v in self.position),
            "xyaxes": " ".join(f"{v:g}" for v in self.xyaxes),
            "fovy": f"{self.fovy_deg:g}",
        }


# 0.48 m from the board range's centre, 16 cm above it, looking along +y and 17 deg down.
SIDE_CAMERA = FixedCamera("global", (0.16, -0.58, 1.30), (1.0, 0.0, 0.0, 0.0, 0.298, 0.954), 50.0)
GLOBAL_CAMERA = SIDE_CAMERA.name


@dataclass(frozen=True)
class GlobalView:
    size: int = 224  # px, what the trunk reads
    zoom: int = 1  # render at zoom * size and crop around the TCP (1: the whole view)
    lookahead: float = 0.05  # m along the TCP's z (the tool axis) to the crop's centre: about the plug tip

    def __post_init__(self) -> None:
        if int(self.size) < 1 or int(self.zoom) < 1:
            raise ValueError(f"GlobalView size and zoom must be >= 1, got {self.size} and {self.zoom}")

    @property
    def render_size(self) -> int:
        return int(self.size * self.zoom)


def crop_around(image: NDArray[np.uint8], u: float, v: float, size: int) -> NDArray[np.uint8]:
    """The `size` x `size` window of `image` centred at (u, v), shifted to stay inside it."""
    h, w = image.shape[:2]
    top = int(np.clip(round(v - size / 2), 0, h - size))
    left = int(np.clip(round(u - size / 2), 0, w - size))
    return image[top : top + size, left : left + size]


def render_global(
    cell: RobotIO, tcp_pose: ArrayLike, view: GlobalView, camera: FixedCamera = SIDE_CAMERA
) -> NDArray[np.uint8]:
    """The (size, size, 3) view of a live cell (any RobotIO: it calls `render` only), the TCP at `tcp_pose`
    (the observation's measured world xyz + quaternion wxyz)."""
    n = view.render_size
    image = cell.render(camera.name, n, n)
    if view.zoom == 1:
        return image
    pose = np.asarray(tcp_pose, float)
    centre = pose[:3] + view.lookahead * quat_wxyz_to_rot(pose[3:])[:, 2]
    u, v = camera.project(centre, n)
    return crop_around(image, u, v, view.size)


__all__ = ["GLOBAL_CAMERA", "SIDE_CAMERA", "FixedCamera", "GlobalView", "crop_around", "render_global"]
