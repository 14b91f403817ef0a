"""Optional depth refinement of the tracker's target port: point-to-plane ICP (open3d) of the wrist
cameras' depth against the target component's CAD, started at the tracker's estimate.

A post-processing step on a :class:`TrackResult`; the tracker itself does not change.
``refine_port(result, module, port, depth, cameras, world_T_tcp)`` back-projects each depth image through
the tracker's camera models into the world, keeps the points of a region around the target port (inside
the component's CAD bounds plus a margin, within ``crop_radius`` of the port mouth, above the board top
and not in front of the mouth plane, which leaves out the board, the neighbours, the plug and the
gripper), expresses them in the estimated component frame, and registers them to points sampled on the
component's CAD boxes (``board/cad.py``, the geometry the workcell renders). The registration is a
correction of the whole component; the port follows from the CAD. It is applied only when it passes the
gates (enough points, most of them on the CAD surface after the fit, a small correction); otherwise the tracker's
estimate comes back unchanged with the reason in the :class:`IcpReport`.

Depth images are metres along the optical axis (camera z, as MuJoCo renders them); 0, NaN and inf mean
no return. A depth image of another size than its camera model is mapped pixel centre to pixel centre.
"""

from __future__ import annotations

import math
import time
from collections.abc import Mapping
from dataclasses import dataclass
from functools import cache
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from insertkit.board import cad
from insertkit.calib.camera import CameraModel
from insertkit.tracker.errors import CalibrationMismatchError, TrackerError
from insertkit.tracker.geometry import undistort_normalized
from insertkit.tracker.keypoints import board_T_component
from insertkit.tracker.tracker import TrackResult
from insertkit.transforms import Mat4, inv, so3_log, transform_points

if TYPE_CHECKING:
    from open3d.geometry import PointCloud


class IcpConfigError(TrackerError, ValueError):
    """An ICP setting is out of range."""


class Open3DMissingError(TrackerError, ImportError):
    """open3d cannot be imported (the depth ICP needs it; nothing else in the tracker does)."""


def _open3d():
    """open3d, imported on first use: its wheel needs the system's libusb-1.0 just to import."""
    try:
        import open3d
    except (ImportError, OSError) as e:
        raise Open3DMissingError(
            f"the depth ICP needs open3d ({e}); install it with `pip install open3d-cpu` and, on Debian or "
            "Ubuntu, `apt-get install libusb-1.0-0`"
        ) from None
    return open3d


@dataclass(frozen=True)
class IcpConfig:
    # m: depth pixels are taken every this far apart on the target (a pixel step at its distance). Not
    # a voxel average: that puts points inside the 1 mm cage walls' corners and biases the fit.
    point_spacing: float = 0.0008
    model_spacing: float = 0.0005  # m: grid of the points sampled on the CAD faces
    # Coarse to fine: one point-to-plane ICP per entry, matching depth points within that distance (m) of
    # the model and weighting them with a Tukey kernel of the same width. The wide first stage gives the
    # basin (about 0.5 mm, 0.5 deg: the cage walls are 1 mm thick), the narrow last one keeps points near
    # edges from pulling across them.
    correspondence: tuple[float, ...] = (0.002, 0.0006, 0.0002)
    iterations: int = 30  # per stage
    crop_radius: float = 0.03  # m around the target port's mouth
    crop_margin: float = 0.002  # m around the component's CAD bounds
    clearance: float = 0.001  # m above the board top and before the mouth plane, left out
    min_depth: float = 0.07  # m, the cameras' near clip: nearer returns are not points
    # --- gates: the correction is applied only when all pass ------------------------------------------
    min_points: int = 300  # depth points in the region
    # fraction of the depth points on the CAD surface after the fit. Correct fits of noise-free depth
    # score 0.98-0.99; a fit locked one 1 mm cage wall off (from starts >= ~1 mm, 1 deg away) 0.86-0.94.
    min_fitness: float = 0.95
    max_shift: float = 0.002  # m: a larger move of the port is a wrong fit, not a refinement
    max_rotation: float = math.radians(2.0)  # rad

    def __post_init__(self) -> None:
        def check(name: str, ok: bool, want: str) -> None:
            if not ok:
                raise IcpConfigError(f"IcpConfig.{name} = {getattr(self, name)!r}: use {want}")

        def number(v: object) -> bool:
            return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)

        c = self.correspondence
        check(
            "correspondence",
            isinstance(c, tuple)
            and len(c) > 0
            and all(number(d) and d > 0 for d in c)
            and list(c) == sorted(c, reverse=True),
            "a non-empty tuple of distances > 0 (m), widest first",
        )
        for name in ("iterations", "min_points"):
            v = getattr(self, name)
            check(name, isinstance(v, int) and not isinstance(v, bool) and v >= 1, "an integer >= 1")
        check(
            "min_fitness", number(self.min_fitness) and 0.0 <= self.min_fitness <= 1.0, "a fraction in [0, 1]"
        )
        for name in (
            "point_spacing",
            "model_spacing",
            "crop_radius",
            "min_depth",
            "max_shift",
            "max_rotation",
        ):
            check(
                name, number(getattr(self, name)) and getattr(self, name) > 0, "a finite number > 0 (m, rad)"
            )
        for name in ("crop_margin", "clearance"):
            check(name, number(getattr(self, name)) and getattr(self, name) >= 0, "a finite number >= 0 (m)")


@dataclass(frozen=True)
class IcpReport:
    """What the refinement did. ``status`` is ``applied`` or the gate that kept the tracker's estimate."""

    applied: bool
    status: str  # applied | no_depth | few_points | icp_failed | fitness | shift | rotation
    reason: str
    n_points: int = 0  # depth points registered (in the region, at the pixel step)
    fitness: float = float("nan")  # fraction of them on the CAD surface after the fit
    # point-to-plane, of the points on the surface: reported, not gated (the surface tolerance bounds it)
    rmse_m: float = float("nan")
    shift_m: float = float("nan")  # how far the correction moves the port origin
    rotation_rad: float = float("nan")  # the correction's rotation angle
    latency_s: float = 0.0


def refine_port(
    result: TrackResult,
    module: str,
    port: str,
    depth: Mapping[str, NDArray[np.floating]] | None,
    cameras: Mapping[str, CameraModel],
    world_T_tcp: Mat4,
    config: IcpConfig | None = None,
) -> tuple[Mat4, IcpReport]:
    """``(world_T_port, report)``: the ICP-refined port pose, or the tracker's when a gate fails."""
    o3d = _open3d()

    t0 = time.perf_counter()
    cfg = config or IcpConfig()
    world_T_port, _ = result.port(module, port)  # raises UnknownTargetError for a module not found
    est = result.components[module]
    world_T_c = est.world_T_component

    def keep(status: str, reason: str, **kw) -> tuple[Mat4, IcpReport]:
        return world_T_port, IcpReport(False, status, reason, latency_s=time.perf_counter() - t0, **kw)

    if not depth:
        return keep("no_depth", "no depth images")
    unknown = sorted(set(depth) - set(cameras))
    if unknown:
        raise CalibrationMismatchError(
            f"depth for camera(s) {unknown} that have no camera model; the models are for {sorted(cameras)}"
        )
    region, model = _target(est.kind, port, cfg)
    pts = [
        _crop_points(depth[n], cameras[n], inv(world_T_c) @ world_T_tcp @ cameras[n].tool_T_cam, region, cfg)
        for n in sorted(depth)
    ]
    scene = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.concatenate(pts)))
    n = len(scene.points)
    if n < cfg.min_points:
        return keep("few_points", f"{n} depth points on the target (need {cfg.min_points})", n_points=n)
    scene_T_model = _register(scene, model, cfg)
    if scene_T_model is None:
        return keep("icp_failed", "ICP found no correspondences", n_points=n)
    fitness, rmse = _fit_quality(scene, model, scene_T_model, cfg)
    # the scene is in the estimated component frame and ICP maps it onto the model: the component is
    # world_T_c @ inv(scene_T_model)
    refined = world_T_c @ inv(scene_T_model) @ region.c_T_port
    delta = inv(world_T_port) @ refined
    stats: dict[str, Any] = {
        "n_points": n,
        "fitness": fitness,
        "rmse_m": rmse,
        "shift_m": float(np.linalg.norm(delta[:3, 3])),
        "rotation_rad": float(np.linalg.norm(so3_log(delta[:3, :3]))),
    }
    for status, value, bad, limit, unit in (
        ("fitness", stats["fitness"], stats["fitness"] < cfg.min_fitness, cfg.min_fitness, ""),
        ("shift", stats["shift_m"] * 1e3, stats["shift_m"] > cfg.max_shift, cfg.max_shift * 1e3, " mm"),
        (
            "rotation",
            math.degrees(stats["rotation_rad"]),
            stats["rotation_rad"] > cfg.max_rotation,
            math.degrees(cfg.max_rotation),
            " deg",
        ),
    ):
        if bad:
            return keep(status, f"ICP {status} {value:.3g}{unit} outside the gate {limit:.3g}{unit}", **stats)
    return refined, IcpReport(True, "applied", "applied", latency_s=time.perf_counter() - t0, **stats)


def _register(scene: PointCloud, model: PointCloud, cfg: IcpConfig) -> Mat4 | None:
    """Coarse-to-fine point-to-plane ICP from the identity (the tracker's estimate); None when it fails."""
    o3d = _open3d()

    reg = o3d.pipelines.registration
    T = np.eye(4)
    for d in cfg.correspondence:
        fit = reg.registration_icp(
            scene,
            model,
            d,
            T,
            reg.TransformationEstimationPointToPlane(reg.TukeyLoss(d)),
            reg.ICPConvergenceCriteria(max_iteration=cfg.iterations),
        )
        if not len(fit.correspondence_set) or not np.all(np.isfinite(fit.transformation)):
            return None
        T = np.asarray(fit.transformation)
    return T


def _fit_quality(
    scene: PointCloud, model: PointCloud, scene_T_model: Mat4, cfg: IcpConfig
) -> tuple[float, float]:
    """The fraction of depth points on the CAD surface (nearest model point within correspondence[0],
    point-to-plane residual within correspondence[-1]) and the point-to-plane RMSE of those (m).
    (open3d's fitness and inlier_rmse are point-to-point: set by the model's grid more than by the fit.)"""
    o3d = _open3d()

    ev = o3d.pipelines.registration.evaluate_registration(scene, model, cfg.correspondence[0], scene_T_model)
    corr = np.asarray(ev.correspondence_set)
    if not len(corr):
        return 0.0, float("nan")
    moved = transform_points(scene_T_model, np.asarray(scene.points)[corr[:, 0]])
    r = np.einsum(
        "ij,ij->i", moved - np.asarray(model.points)[corr[:, 1]], np.asarray(model.normals)[corr[:, 1]]
    )
    on = np.abs(r) <= cfg.correspondence[-1]
    rmse = float(np.sqrt(np.mean(r[on] ** 2))) if on.any() else float("nan")
    return float(on.sum() / len(scene.points)), rmse


@dataclass(frozen=True)
class _Region:
    """Where the target's depth points are, in the component frame."""

    c_T_port: Mat4
    lo: NDArray[np.float64]  # (3,) box corners: the CAD bounds plus the margin, cut to the crop sphere
    hi: NDArray[np.float64]
    centre: NDArray[np.float64]  # the port mouth
    radius: float
    up: NDArray[np.float64]  # board normal, in the component frame
    floor: float  # keep points with p . up above this (board top + clearance)
    axis: NDArray[np.float64]  # port +z (insertion direction), in the component frame
    mouth_limit: float  # keep points with p . axis above this (mouth plane - clearance)

    @staticmethod
    def around(kind: str, port: str, cfg: IcpConfig) -> _Region:
        pts, _ = _model_points(kind, cfg.model_spacing)
        frames = _component(kind).frames
        c_T_p = frames[port]
        centre, axis = frames[f"{port}_mouth"][:3, 3], c_T_p[:3, 2]
        lo = np.maximum(pts.min(0) - cfg.crop_margin, centre - cfg.crop_radius)
        hi = np.minimum(pts.max(0) + cfg.crop_margin, centre + cfg.crop_radius)
        # Every placement is a translation in the board plane and a yaw, so the board top's height in the
        # component frame is the same on every rail (rail 0, offset 0 stands for all).
        c_T_b = inv(board_T_component(kind, 0, 0.0, 0.0))
        up = c_T_b[:3, 2]
        floor = float(transform_points(c_T_b, [0.0, 0.0, cad.BASE_TOP_Z])[0] @ up)
        return _Region(
            c_T_p,
            lo,
            hi,
            centre,
            cfg.crop_radius,
            up,
            floor + cfg.clearance,
            axis,
            float(centre @ axis) - cfg.clearance,
        )

    def contains(self, p: NDArray[np.float64]) -> NDArray[np.bool_]:
        return (
            np.all((p >= self.lo) & (p <= self.hi), axis=1)
            & (np.einsum("ij,ij->i", p - self.centre, p - self.centre) <= self.radius**2)
            & (p @ self.up > self.floor)
            & (p @ self.axis > self.mouth_limit)
        )


@cache
def _component(kind: str) -> cad.Component:
    return {"nic_card": cad.nic_card, "sc_port": cad.sc_port}[kind]()


def _crop_points(
    depth: NDArray[np.floating], cam: CameraModel, c_T_cam: Mat4, region: _Region, cfg: IcpConfig
) -> NDArray[np.float64]:
    """Depth points (N, 3) of one view inside ``region``, in the component frame."""
    d = np.asarray(depth)
    if d.ndim != 2:
        raise CalibrationMismatchError(
            f"depth image of camera {cam.name!r} has shape {d.shape}; expected (H, W)"
        )
    h, w = d.shape
    sx, sy = w / cam.width, h / cam.height
    cam_T_c = inv(c_T_cam)
    # Only the pixels where the region can appear: the bounding rectangle of its box's projection.
    corners = np.array([[x, y, z] for x in (0, 1) for y in (0, 1) for z in (0, 1)], float)
    in_cam = transform_points(cam_T_c, region.lo + corners * (region.hi - region.lo))
    if np.any(in_cam[:, 2] <= cfg.min_depth):
        u0, v0, u1, v1 = 0, 0, w - 1, h - 1
    else:
        uv = cam.project(in_cam)
        u0, v0 = np.floor(((uv.min(0) + 0.5) * (sx, sy)) - 0.5).astype(int)
        u1, v1 = np.ceil(((uv.max(0) + 0.5) * (sx, sy)) - 0.5).astype(int)
        u0, v0, u1, v1 = max(u0, 0), max(v0, 0), min(u1, w - 1), min(v1, h - 1)
    zc = transform_points(cam_T_c, region.centre)[0, 2]
    step = max(1, round(cfg.point_spacing * cam.fx * sx / zc)) if zc > cfg.min_depth else 1
    vv, uu = np.mgrid[v0 : v1 + 1 : step, u0 : u1 + 1 : step]
    z = d[vv, uu].ravel().astype(np.float64)
    # depths outside the region box's range along the optical axis cannot be in it (cheap, before lifting)
    good = np.isfinite(z) & (z > max(cfg.min_depth, in_cam[:, 2].min())) & (z < in_cam[:, 2].max())
    uv = np.column_stack([(uu.ravel()[good] + 0.5) / sx - 0.5, (vv.ravel()[good] + 0.5) / sy - 0.5])
    xy = undistort_normalized(cam, uv)
    p = transform_points(c_T_cam, np.column_stack([xy * z[good, None], z[good]]))
    return p[region.contains(p)]


@cache
def _target(kind: str, port: str, cfg: IcpConfig):
    """The crop region of a port and the ICP target: an open3d cloud with normals of the CAD surface
    points that a depth point in the region can match (the region, widened by the largest correction)."""
    o3d = _open3d()

    region = _Region.around(kind, port, cfg)
    pts, normals = _model_points(kind, cfg.model_spacing)
    reach = cfg.correspondence[0] + cfg.max_shift
    near = np.all((pts >= region.lo - reach) & (pts <= region.hi + reach), axis=1)
    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pts[near]))
    cloud.normals = o3d.utility.Vector3dVector(normals[near])
    return region, cloud


@cache
def _model_points(kind: str, spacing: float) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Points and outward normals on a grid of ``spacing`` over the faces of the component's CAD boxes,
    less those inside another box (faces no camera can see)."""
    boxes = [p for p in _component(kind).parts if isinstance(p, cad.Box)]
    pts, nrm = [], []
    for box in boxes:
        half = np.asarray(box.size) / 2
        for axis in range(3):
            a, b = [i for i in range(3) if i != axis]
            ga = np.linspace(-half[a], half[a], max(2, round(2 * half[a] / spacing) + 1))
            gb = np.linspace(-half[b], half[b], max(2, round(2 * half[b] / spacing) + 1))
            A, B = np.meshgrid(ga, gb, indexing="ij")
            for sign in (-1.0, 1.0):
                local = np.zeros((A.size, 3))
                local[:, a], local[:, b], local[:, axis] = A.ravel(), B.ravel(), sign * half[axis]
                n = np.zeros(3)
                n[axis] = sign
                pts.append(transform_points(box.c_T_box, local))
                nrm.append(np.broadcast_to(box.c_T_box[:3, :3] @ n, (len(local), 3)))
    p, n = np.concatenate(pts), np.concatenate(nrm)
    hidden = np.zeros(len(p), bool)
    for box in boxes:
        half = np.asarray(box.size) / 2
        near = np.flatnonzero(np.sum((p - box.c_T_box[:3, 3]) ** 2, axis=1) < half @ half)
        local = transform_points(inv(box.c_T_box), p[near])
        hidden[near[np.all(np.abs(local) < half - 1e-6, axis=1)]] = True
    return p[~hidden], n[~hidden]


__all__ = ["IcpConfig", "IcpConfigError", "IcpReport", "refine_port"]
