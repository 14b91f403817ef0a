"""Camera models: pinhole + OpenCV distortion (plumb_bob k1 k2 p1 p2, the Cal3DS2 model; + k3; or the
rational model k1-k6), image size, and the camera's pose in the tool (TCP) frame. Camera frames are
OpenCV optical frames."""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np
from numpy.typing import NDArray

from insertkit.api import CAMERAS
from insertkit.calib.projection import cal_vector, project_camera_points
from insertkit.transforms import Mat4, inv, make_T, rot_y, rot_z

CAMERA_NAMES = CAMERAS  # the wrist cameras, in the order of the policy API's `images` observation
# Basler wrist cameras of the cell: 1152 x 1024, VFOV 44.98 deg (fx = fy ~ 1236.6 px).
FULL_WIDTH, FULL_HEIGHT = 1152, 1024
FOVY_DEG = 44.982
# Optical centres in the TCP frame (reference: computed from the xacro), and the mount yaw per camera.
TCP_P_CAM = {
    "left": (-0.1005, -0.058, -0.205),
    "center": (0.0, -0.116, -0.205),
    "right": (0.1005, -0.058, -0.205),
}
MOUNT_YAW_DEG = {"left": 30.0, "center": 90.0, "right": 150.0}
MOUNT_PITCH_DEG = -75.0
# Distortion models by their coefficients, in OpenCV's order (so `dist` is OpenCV's distCoeffs as is).
DISTORTION_TERMS = {
    "plumb_bob": ("k1", "k2", "p1", "p2"),
    "k3": ("k1", "k2", "p1", "p2", "k3"),
    "rational": ("k1", "k2", "p1", "p2", "k3", "k4", "k5", "k6"),
}


def distortion_model(dist: tuple[float, ...]) -> str:
    """The model whose coefficients `dist` holds (by their number)."""
    for name, terms in DISTORTION_TERMS.items():
        if len(dist) == len(terms):
            return name
    raise ValueError(
        f"dist has {len(dist)} coefficients; use 4 (k1 k2 p1 p2), 5 (+ k3) or 8 (rational, k1 k2 p1 p2 k3-k6)"
    )


@dataclass(frozen=True)
class CameraModel:
    name: str
    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float
    dist: tuple[float, ...] = (0.0, 0.0, 0.0, 0.0)  # OpenCV order; its length names the model
    tool_T_cam: Mat4 = field(default_factory=lambda: np.eye(4))
    # "tool": a wrist camera, tool_T_cam is its pose in the TCP frame; "base": a camera fixed in the cell
    # (eye-to-hand), its pose in the robot base frame is `base_T_cam` (kept in the same slot, so the
    # solver and the uncertainty treat both alike) and `tool_T_cam` must not be used
    mount: str = "tool"

    def __post_init__(self) -> None:
        distortion_model(self.dist)  # a length no model has is refused here, not at the first projection

    @property
    def distortion_model(self) -> str:
        return distortion_model(self.dist)

    @property
    def base_T_cam(self) -> Mat4:
        if self.mount != "base":
            raise ValueError(f"camera {self.name!r} is on the wrist: it has tool_T_cam, not base_T_cam")
        return self.tool_T_cam

    @property
    def mount_pose_name(self) -> str:
        return "base_T_cam" if self.mount == "base" else "tool_T_cam"

    @property
    def K(self) -> NDArray[np.float64]:
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    def project(self, cam_points: NDArray[np.float64]) -> NDArray[np.float64]:
        """Pixels (N, 2) of points (N, 3) in this camera's optical frame (OpenCV model, all its terms)."""
        p = np.asarray(cam_points, dtype=float).reshape(-1, 3)
        return project_camera_points(cal_vector(self.fx, self.fy, self.cx, self.cy, self.dist), p).uv

    def project_world(self, world_T_tool: Mat4, world_points: NDArray[np.float64]) -> NDArray[np.float64]:
        if self.mount != "tool":
            raise ValueError(f"camera {self.name!r} is fixed in the cell; project with inv(base_T_cam)")
        cam_T_world = inv(world_T_tool @ self.tool_T_cam)
        p = np.asarray(world_points, dtype=float).reshape(-1, 3) @ cam_T_world[:3, :3].T + cam_T_world[:3, 3]
        return self.project(p)

    def scaled(self, scale: float) -> CameraModel:
        """The same camera at another resolution (intrinsics scale with the pixel grid)."""
        w, h = round(self.width * scale), round(self.height * scale)
        sx, sy = w / self.width, h / self.height
        return replace(
            self,
            width=w,
            height=h,
            fx=self.fx * sx,
            fy=self.fy * sy,
            cx=(self.cx + 0.5) * sx - 0.5,
            cy=(self.cy + 0.5) * sy - 0.5,
        )


def nominal_tool_T_cam(name: str) -> Mat4:
    """Optical frame of a wrist camera in the TCP frame, from the mount's rpy (0, -75 deg, yaw).

    The Gazebo camera link looks along its +x; the optical frame has z = link x, x = -link y, y = -link z.
    TCP axes are parallel to tool0 and to the camera mount.
    """
    mount_R_link = rot_z(np.deg2rad(MOUNT_YAW_DEG[name])) @ rot_y(np.deg2rad(MOUNT_PITCH_DEG))
    link_R_opt = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])
    return make_T(mount_R_link @ link_R_opt, TCP_P_CAM[name])


def nominal_camera(name: str, scale: float = 1.0) -> CameraModel:
    """The ideal pinhole camera the workcell renders (principal point at the image centre).

    Pixel centres are at integer coordinates (OpenCV), so the centre of a W-wide image is (W - 1) / 2.
    MuJoCo derives fx = fy from the vertical field of view and the rendered height, so a scale whose
    rounding changes the aspect ratio still gets square pixels here (CameraModel.scaled would not).
    """
    if name not in CAMERA_NAMES:
        raise ValueError(f"camera {name!r} is not known; use one of {CAMERA_NAMES}")
    w, h = round(FULL_WIDTH * scale), round(FULL_HEIGHT * scale)
    f = (h / 2) / np.tan(np.deg2rad(FOVY_DEG) / 2)
    return CameraModel(name, w, h, f, f, (w - 1) / 2, (h - 1) / 2, tool_T_cam=nominal_tool_T_cam(name))


def nominal_rig(scale: float = 1.0) -> dict[str, CameraModel]:
    return {name: nominal_camera(name, scale) for name in CAMERA_NAMES}
