"""The oracle detector: the true scene's CAD keypoints projected into each camera, with injected noise.

It exists to diagnose the geometry apart from detection. Visibility: a keypoint behind the camera, outside
the image (less a margin) or hidden behind nearer geometry is not reported; occlusion is tested against a
rendered depth image when one is given (the keypoint is visible when some pixel of its 3x3 neighbourhood
shows a surface no nearer than the keypoint, less ``depth_tolerance``). Then each reported pixel gets
Gaussian noise of ``sigma_px``, a fraction ``dropout`` of keypoints is dropped, and a fraction
``outlier_fraction`` is moved by a gross error of ``outlier_px`` (uniform magnitude, random direction).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from insertkit.board.config import BoardConfig
from insertkit.calib.camera import CameraModel
from insertkit.tracker.detection import Detection
from insertkit.tracker.scene import scene_keypoints
from insertkit.transforms import Mat4, inv


@dataclass(frozen=True)
class OracleConfig:
    sigma_px: float = 0.5  # pixel noise, in the calibrated camera's pixels
    outlier_fraction: float = 0.0
    outlier_px: tuple[float, float] = (8.0, 80.0)
    dropout: float = 0.0
    margin_px: float = 2.0
    depth_tolerance: float = 0.002  # m
    min_depth: float = 0.07  # m, the cameras' near clip


def visible_projection(
    cam: CameraModel,
    world_T_tcp: Mat4,
    world_p: NDArray[np.float64],
    depth: NDArray[np.float32] | None = None,
    margin_px: float = 2.0,
    depth_tolerance: float = 0.002,
    min_depth: float = 0.07,
) -> tuple[NDArray[np.float64], NDArray[np.bool_]]:
    """Pixels (N, 2) of world points in ``cam`` and which of them the camera sees."""
    cam_T_world = inv(world_T_tcp @ cam.tool_T_cam)
    pc = world_p @ cam_T_world[:3, :3].T + cam_T_world[:3, 3]
    z = pc[:, 2]
    ok = z > min_depth
    uv = np.full((len(pc), 2), np.nan)
    if ok.any():
        uv[ok] = cam.project(pc[ok])
    inside = (
        ok
        & (uv[:, 0] >= -0.5 + margin_px)
        & (uv[:, 0] <= cam.width - 0.5 - margin_px)
        & (uv[:, 1] >= -0.5 + margin_px)
        & (uv[:, 1] <= cam.height - 0.5 - margin_px)
    )
    if depth is not None and inside.any():
        h, w = depth.shape[:2]
        sx, sy = w / cam.width, h / cam.height
        idx = np.flatnonzero(inside)
        ud = np.rint((uv[idx, 0] + 0.5) * sx - 0.5).astype(int)
        vd = np.rint((uv[idx, 1] + 0.5) * sy - 0.5).astype(int)
        best = np.full(len(idx), -np.inf)
        for dv in (-1, 0, 1):
            for du in (-1, 0, 1):
                uu, vv = np.clip(ud + du, 0, w - 1), np.clip(vd + dv, 0, h - 1)
                best = np.maximum(best, depth[vv, uu])
        # MuJoCo depth is distance along the optical axis (camera z), like ``z``.
        inside[idx] = best >= z[idx] - depth_tolerance
    return uv, inside


class OracleDetector:
    """Projects the true scene's keypoints; the noise draws come from the generator passed to ``detect``."""

    def __init__(self, cameras: Mapping[str, CameraModel], config: OracleConfig | None = None) -> None:
        self.cameras = dict(cameras)
        self.config = config or OracleConfig()

    def detect(
        self,
        board: BoardConfig,
        world_T_tcp: Mat4,
        rng: np.random.Generator,
        depth: Mapping[str, NDArray[np.float32]] | None = None,
    ) -> dict[str, Detection]:
        c = self.config
        scene = scene_keypoints(board)
        out: dict[str, Detection] = {}
        for name, cam in self.cameras.items():
            uv, vis = visible_projection(
                cam,
                world_T_tcp,
                scene.world_p,
                None if depth is None else depth.get(name),
                c.margin_px,
                c.depth_tolerance,
                c.min_depth,
            )
            idx = np.flatnonzero(vis)
            if c.dropout > 0:
                idx = idx[rng.random(len(idx)) >= c.dropout]
            pix = uv[idx] + rng.normal(0.0, c.sigma_px, (len(idx), 2))
            if c.outlier_fraction > 0 and len(idx):
                bad = rng.random(len(idx)) < c.outlier_fraction
                ang = rng.uniform(0, 2 * np.pi, bad.sum())
                mag = rng.uniform(*c.outlier_px, bad.sum())
                pix[bad] += np.column_stack([np.cos(ang), np.sin(ang)]) * mag[:, None]
            # a detector reports pixels inside its image: an outlier pushed outside is lost
            keep = (
                (pix[:, 0] >= -0.5)
                & (pix[:, 0] <= cam.width - 0.5)
                & (pix[:, 1] >= -0.5)
                & (pix[:, 1] <= cam.height - 0.5)
            )
            idx, pix = idx[keep], pix[keep]
            out[name] = Detection(
                name,
                tuple(scene.names[i] for i in idx),
                pix,
                np.ones(len(idx)),
                np.full(len(idx), max(c.sigma_px, 0.05)),
                tuple(scene.instances[i] for i in idx),
            )
        return out


__all__ = ["OracleConfig", "OracleDetector", "visible_projection"]
