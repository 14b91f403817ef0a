"""In-hand plug pose from the wrist images: a multi-view, CAD-edge fit of the plug's pose in the TCP frame.

The wrist cameras are rigid on the tool (calibrated `tool_T_cam`) and the plug is rigid in the gripper,
so one 6-DoF unknown, `tcp_T_tip`, explains the plug in all three images. Starting from the configured
grasp (about 2 mm / 0.04 rad off in eval), the fit

1. builds the plug's CAD as convex parts (`board.cad.plug`) with their feature edges,
2. per camera, keeps the edges a camera can see at the current estimate (an edge with a front-facing
   face), samples them every few pixels and drops samples hidden by another plug part or by the
   gripper (its CAD, also convex parts, given in the TCP frame),
3. scores the samples against the image's edges: the distance transform of a Canny edge map (grey and
   per channel), sampled bilinearly, with a soft-L1 loss so a background edge near the outline cannot
   pull hard,
4. solves for the pose correction with `scipy.optimize.least_squares`, re-selecting visible edges
   between rounds.

It is pure: images, camera models, CAD and a prior in, a pose and fit statistics out. Why edges and not
`plug_corners` + solvePnP: half of the plug keypoints (the ones 20 mm behind the SFP face, the SC
housing corners behind the chamfer) are not image features a classical detector can find; PnP on
keypoints needs the tracker's learned keypoint detector and can sit behind the same estimator
interface once that exists.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import cast

import cv2
import numpy as np
from numpy.typing import NDArray
from scipy.ndimage import map_coordinates
from scipy.optimize import least_squares
from scipy.spatial import ConvexHull

from insertkit.board import cad
from insertkit.calib.camera import CameraModel
from insertkit.transforms import Mat4, inv, make_T, so3_exp, so3_log

# Plug parts fused into one convex solid for the edge model (the SFP's 1 mm tip slab and its body share
# the cross-section, so their union is one box whose front face is the tip face).
PART_GROUPS = {
    "sfp": (("module", ("tip_contact", "tip_noncontact", "body")), ("boot", ("boot",))),
    "sc": (
        ("housing_0", ("housing_0",)),
        ("housing_1", ("housing_1",)),
        ("rear", ("rear_body",)),
        ("boot", ("boot",)),
    ),
}


@dataclass(frozen=True)
class ConvexPart:
    """A convex solid with its feature edges (edges between faces that are not coplanar)."""

    name: str
    vertices: NDArray[np.float64]  # (V, 3)
    edges: NDArray[np.int64]  # (K, 2) vertex indices
    edge_faces: NDArray[np.int64]  # (K, 2) indices into normals/offsets
    normals: NDArray[np.float64]  # (F, 3) outward unit normals
    offsets: NDArray[np.float64]  # (F,) n . x + d = 0 on the face

    def moved(self, T: Mat4) -> ConvexPart:
        R, p = T[:3, :3], T[:3, 3]
        normals = self.normals @ R.T
        return ConvexPart(
            self.name,
            self.vertices @ R.T + p,
            self.edges,
            self.edge_faces,
            normals,
            self.offsets - normals @ p,
        )


def convex_part(name: str, vertices: NDArray[np.float64]) -> ConvexPart:
    """Convex hull of `vertices` with coplanar triangles merged into faces."""
    hull = ConvexHull(np.asarray(vertices, float))
    eq = hull.equations  # (T, 4): n, d with n . x + d <= 0 inside
    faces: list[int] = []  # triangle -> merged face index
    reps: list[NDArray[np.float64]] = []
    for e in eq:
        for k, r in enumerate(reps):
            if np.dot(r[:3], e[:3]) > 1 - 1e-9 and abs(r[3] - e[3]) < 1e-9:
                faces.append(k)
                break
        else:
            reps.append(e)
            faces.append(len(reps) - 1)
    edge_tris: dict[tuple[int, int], list[int]] = {}
    for t, simplex in enumerate(hull.simplices):
        for a, b in ((0, 1), (1, 2), (2, 0)):
            key = (int(min(simplex[a], simplex[b])), int(max(simplex[a], simplex[b])))
            edge_tris.setdefault(key, []).append(t)
    edges, edge_faces = [], []
    for key, tris in edge_tris.items():
        fa, fb = faces[tris[0]], faces[tris[-1]]
        if fa != fb:
            edges.append(key)
            edge_faces.append((fa, fb))
    R = np.array(reps)
    return ConvexPart(
        name, hull.points.copy(), np.array(edges, np.int64), np.array(edge_faces, np.int64), R[:, :3], R[:, 3]
    )


def box_vertices(size: Sequence[float], T: Mat4) -> NDArray[np.float64]:
    h = np.asarray(size, float) / 2
    corners = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)]) * h
    return corners @ T[:3, :3].T + T[:3, 3]


def plug_model(plug_type: str) -> list[ConvexPart]:
    """The plug's CAD (tip frame) as convex parts for the edge fit."""
    comp = cad.plug(plug_type)
    verts: dict[str, NDArray[np.float64]] = {}
    for part in comp.parts:
        verts[part.name] = (
            box_vertices(part.size, part.c_T_box) if isinstance(part, cad.Box) else np.asarray(part.vertices)
        )
    groups = PART_GROUPS.get(plug_type, tuple((n, (n,)) for n in verts))
    return [convex_part(name, np.vstack([verts[m] for m in members])) for name, members in groups]


# --- images -------------------------------------------------------------------------------------
def edge_distance(image: NDArray[np.uint8], low: int = 20, high: int = 60, cap: float = 20.0) -> NDArray:
    """Distance (px, capped) from every pixel to the nearest Canny edge of the grey image or of any
    colour channel."""
    img = cv2.GaussianBlur(np.asarray(image), (3, 3), 0)
    edges = cast(NDArray[np.uint8], cv2.Canny(cv2.cvtColor(img, cv2.COLOR_RGB2GRAY), low, high))
    for ch in range(3):
        edges |= cast(NDArray[np.uint8], cv2.Canny(np.ascontiguousarray(img[..., ch]), low, high))
    dist = cv2.distanceTransform(255 - edges, cv2.DIST_L2, 5)
    return np.minimum(dist, cap).astype(np.float64)


def _project(cam: CameraModel, cam_T_x: Mat4, pts: NDArray[np.float64]) -> tuple[NDArray, NDArray]:
    p = pts @ cam_T_x[:3, :3].T + cam_T_x[:3, 3]
    return cam.project(p), p[:, 2]


def _inside(poly: NDArray[np.float64], pts: NDArray[np.float64], margin: float) -> NDArray[np.bool_]:
    """Points inside the convex hull of `poly` by more than `margin` px (negative: within -margin
    outside it)."""
    if len(poly) < 3 or not len(pts):
        return np.zeros(len(pts), bool)
    hull = cv2.convexHull(poly.astype(np.float32)).reshape(-1, 2).astype(float)  # clockwise in image
    a, b = hull, np.roll(hull, -1, axis=0)
    edge = b - a
    length = np.maximum(np.linalg.norm(edge, axis=1), 1e-9)
    # Signed distance of every point to every edge line, positive on the hull's inner side.
    cross = edge[None, :, 0] * (pts[:, None, 1] - a[None, :, 1]) - edge[None, :, 1] * (
        pts[:, None, 0] - a[None, :, 0]
    )
    d = cross / length[None, :]
    centre = hull.mean(axis=0)
    sign = np.sign(edge[:, 0] * (centre[1] - a[:, 1]) - edge[:, 1] * (centre[0] - a[:, 0]))
    return np.all(d * sign[None, :] > margin, axis=1)


def visible_samples(
    parts: Sequence[ConvexPart],
    occluders: Sequence[ConvexPart],
    tcp_T_tip: Mat4,
    cam: CameraModel,
    spacing_px: float = 2.0,
) -> NDArray[np.float64]:
    """Points (tip frame) on the plug edges this camera sees at `tcp_T_tip`: edges with a face toward
    the camera, sampled every `spacing_px`, minus samples inside another part's outline or within
    1.5 px of an occluder's (occluders in the TCP frame), and samples outside the image."""
    cam_T_tcp = inv(cam.tool_T_cam)
    cam_T_tip = cam_T_tcp @ tcp_T_tip
    chunks, owners = [], []
    for i, part in enumerate(parts):
        facing = part.moved(cam_T_tip).offsets > 1e-9  # n . 0 + d > 0: the camera is outside the face
        for a, b in part.edges[facing[part.edge_faces].any(axis=1)]:
            pa, pb = part.vertices[a], part.vertices[b]
            ua, _ = _project(cam, cam_T_tip, np.array([pa, pb]))
            n = max(2, int(np.linalg.norm(ua[1] - ua[0]) / spacing_px))
            t = (np.arange(n) + 0.5) / n
            chunks.append(pa + t[:, None] * (pb - pa))
            owners.append(np.full(n, i))
    if not chunks:
        return np.zeros((0, 3))
    pts, owner = np.vstack(chunks), np.concatenate(owners)
    px, z = _project(cam, cam_T_tip, pts)
    keep = (
        (z > 0) & (px[:, 0] >= 1) & (px[:, 1] >= 1) & (px[:, 0] < cam.width - 2) & (px[:, 1] < cam.height - 2)
    )
    for j, part in enumerate(parts):
        other = keep & (owner != j)
        if other.any():
            poly = _project(cam, cam_T_tip, part.vertices)[0]
            hidden = np.zeros(len(pts), bool)
            hidden[other] = _inside(poly, px[other], 1.0)
            keep &= ~hidden
    for occ in occluders:
        if keep.any():
            poly = _project(cam, cam_T_tcp, occ.vertices)[0]
            hidden = np.zeros(len(pts), bool)
            hidden[keep] = _inside(poly, px[keep], -1.5)
            keep &= ~hidden
    return pts[keep]


@dataclass(frozen=True)
class InHandFit:
    tcp_T_tip: Mat4
    prior_T_fit: Mat4  # correction applied to the prior
    residual_px: float  # median |distance| of the final samples to image edges
    samples: int
    converged: bool


def fit_inhand_pose(
    images: Mapping[str, NDArray[np.uint8]],
    cameras: Mapping[str, CameraModel],
    plug_type: str,
    tcp_T_tip_prior: Mat4,
    occluders: Sequence[ConvexPart] = (),
    rounds: int = 4,
    spacing_px: float = 2.0,
    f_scale_px: float = 1.5,
    max_correction: tuple[float, float] = (0.006, 0.12),
) -> InHandFit:
    """Fit `tcp_T_tip` to the plug's edges in `images` (camera name -> RGB uint8, the size of the
    matching `cameras` entry), starting from `tcp_T_tip_prior`. A fit that moves further than
    `max_correction` (m, rad) from the prior, or that ends with a median residual over 2.5 px, is
    reported as not converged (the caller keeps the prior)."""
    parts = plug_model(plug_type)
    prior = np.asarray(tcp_T_tip_prior, float)
    dts = {name: edge_distance(img) for name, img in images.items()}
    x = np.zeros(6)

    def pose(v: NDArray[np.float64]) -> Mat4:
        return prior @ make_T(so3_exp(v[3:]), v[:3])

    samples: dict[str, NDArray[np.float64]] = {}
    for _ in range(rounds):
        T = pose(x)
        samples = {n: visible_samples(parts, occluders, T, cameras[n], spacing_px) for n in images}
        if sum(len(s) for s in samples.values()) < 12:
            break

        def residuals(
            v: NDArray[np.float64], samples: dict[str, NDArray[np.float64]] = samples
        ) -> NDArray[np.float64]:
            Tv = pose(v)
            res = []
            for n, pts in samples.items():
                if not len(pts):
                    continue
                cam = cameras[n]
                px, _ = _project(cam, inv(cam.tool_T_cam) @ Tv, pts)
                res.append(map_coordinates(dts[n], [px[:, 1], px[:, 0]], order=1, mode="nearest"))
            return np.concatenate(res)

        sol = least_squares(
            residuals,
            x,
            x_scale=np.array([1e-3] * 3 + [1e-2] * 3),
            loss="soft_l1",
            f_scale=f_scale_px,
            max_nfev=200,
        )
        x = sol.x
    T = pose(x)
    final = []
    for n, pts in samples.items():
        if len(pts):
            cam = cameras[n]
            px, _ = _project(cam, inv(cam.tool_T_cam) @ T, pts)
            final.append(map_coordinates(dts[n], [px[:, 1], px[:, 0]], order=1, mode="nearest"))
    res = np.concatenate(final) if final else np.array([np.inf])
    med = float(np.median(res))
    d = inv(prior) @ T
    small = (
        np.linalg.norm(d[:3, 3]) <= max_correction[0]
        and np.linalg.norm(so3_log(d[:3, :3])) <= max_correction[1]
    )
    return InHandFit(T, d, med, len(res), bool(small and med <= 2.5))
