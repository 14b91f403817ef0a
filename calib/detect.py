"""Target detection over a capture set (OpenCV's CharucoDetector, findChessboardCornersSB,
findCirclesGrid); views without the board are skipped and listed with the reason.

ChArUco is detected with settings tuned for a partly seen board: OpenCV's defaults interpolate a corner
only between two detected markers, so a board cut by the image edge loses the corners along the cut;
the tuned detector takes a corner beside one marker and re-finds missed markers from the board layout.
It runs on the views OpenCV's defaults leave with too few corners, and its corners are used there;
each image's count before and after is kept for the report (the same where the defaults sufficed).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any, cast

import cv2
import numpy as np
from numpy.typing import NDArray

from insertkit.calib.captureset import CaptureSet
from insertkit.calib.errors import CaptureSetError
from insertkit.calib.grids import ChessboardTarget, CircleGridTarget, detect_chessboard, detect_circle_grid
from insertkit.calib.target import CharucoTarget, Target

MIN_CORNERS = 12  # a view with fewer detected corners is skipped
FIT_TOL_PX = 1.0  # nearby markers' corners about their homography (a corner beside one marker)
AGREE_TOL_PX = 1.0  # such a corner about where that homography puts it


@dataclass(frozen=True)
class Detection:
    camera: str
    view_id: str
    ids: NDArray[np.int32]  # (N,) ChArUco corner ids
    image_points: NDArray[np.float64]  # (N, 2) px, pixel centres at integers
    object_points: NDArray[np.float64]  # (N, 3) m, target frame


@dataclass(frozen=True)
class Skipped:
    camera: str
    view_id: str
    reason: str


@dataclass
class Detections:
    by_camera: dict[str, list[Detection]] = field(default_factory=dict)
    skipped: list[Skipped] = field(default_factory=list)
    # (camera, view id) -> (corners with OpenCV's default ChArUco settings, corners used: the tuned
    # detector's where the defaults gave fewer than min_corners, else the same)
    corner_counts: dict[tuple[str, str], tuple[int, int]] = field(default_factory=dict)

    def count(self, camera: str) -> int:
        return len(self.by_camera.get(camera, []))


def make_detector(target: CharucoTarget, tuned: bool = True) -> cv2.aruco.CharucoDetector:
    """OpenCV's CharucoDetector; `tuned` for partly seen boards (module docstring), else its defaults."""
    params = cv2.aruco.DetectorParameters()
    params.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_SUBPIX
    charuco = cv2.aruco.CharucoParameters()
    if tuned:
        charuco.minMarkers = 1  # a corner beside one detected marker (default: between two)
        charuco.tryRefineMarkers = True  # re-find markers the first pass missed, from the board layout
    return cv2.aruco.CharucoDetector(target.board(), charuco, params)


def detect_image(
    image: NDArray[np.uint8],
    target: Target,
    detector: cv2.aruco.CharucoDetector | None = None,
) -> tuple[NDArray[np.int32], NDArray[np.float64]]:
    """Corner ids (N,) and pixel positions (N, 2) of the board in one image (N may be 0). Chessboards
    and circle grids are found whole or not at all; ids are then the target's point indices."""
    gray = cast(NDArray[np.uint8], cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)) if image.ndim == 3 else image
    if isinstance(target, ChessboardTarget | CircleGridTarget):
        pts = (
            detect_chessboard(gray, target)
            if isinstance(target, ChessboardTarget)
            else detect_circle_grid(gray, target)
        )
        if pts is None:
            return np.zeros(0, np.int32), np.zeros((0, 2))
        return np.arange(len(pts), dtype=np.int32), pts
    det = detector or make_detector(target)
    corners, ids, m_corners, m_ids = det.detectBoard(gray)
    if ids is None or len(ids) == 0:
        return np.zeros(0, np.int32), np.zeros((0, 2))
    ids, pts = ids.reshape(-1).astype(np.int32), corners.reshape(-1, 2).astype(np.float64)
    if det.getCharucoParameters().minMarkers < 2:
        keep = _consistent_with_markers(ids, pts, cast(Any, m_corners), cast(Any, m_ids), target)
        ids, pts = ids[keep], pts[keep]
    return ids, pts


def _consistent_with_markers(
    ids: NDArray[np.int32],
    pts: NDArray[np.float64],
    m_corners: Sequence[NDArray[np.float32]],
    m_ids: NDArray[np.int32] | None,
    target: CharucoTarget,
) -> NDArray[np.bool_]:
    """Which corners to keep. A corner beside two detected markers is what OpenCV's defaults give and is
    kept; one beside a single marker is kept only where the homography of the markers within 1.6
    squares (at least two, fitting their own corners within 1 px) puts it within 1 px of its
    sub-pixel position. Without this check about 1 % of such corners were 2-5 px off on rendered boards
    cut by the image edge (refinement pulled onto a marker edge, or one poorly seen marker)."""
    keep = np.zeros(len(ids), bool)
    if m_ids is None or len(m_ids) == 0:
        return keep
    obj = np.asarray(target.board().getObjPoints(), dtype=np.float64)[m_ids.reshape(-1)][
        :, :, :2
    ]  # (M, 4, 2)
    img = np.asarray(m_corners, dtype=np.float64).reshape(-1, 4, 2)
    centres = obj.mean(1)
    sq = target.square_length
    for k, (cid, uv) in enumerate(zip(ids, pts, strict=True)):
        d = np.linalg.norm(centres - target.corners[cid, :2], axis=1)
        if (d < 0.9 * sq).sum() >= 2:  # the squares touching a corner have centres 0.71 squares away
            keep[k] = True
            continue
        near = d < 1.6 * sq
        if near.sum() < 2:
            continue
        src, dst = obj[near].reshape(-1, 2), img[near].reshape(-1, 2)
        H, _ = cv2.findHomography(src, dst, 0)
        if H is None:
            continue
        fit = cv2.perspectiveTransform(src[None], H)[0]
        p = cv2.perspectiveTransform(target.corners[cid, :2][None, None], H)[0, 0]
        keep[k] = bool(np.abs(fit - dst).max() <= FIT_TOL_PX and np.linalg.norm(p - uv) <= AGREE_TOL_PX)
    return keep


def detect_capture_set(
    cs: CaptureSet,
    min_corners: int = MIN_CORNERS,
    cameras: tuple[str, ...] | None = None,
    progress: Callable[[int], None] | None = None,
) -> Detections:
    """Detect the board in every image; a view with fewer than `min_corners` corners is skipped."""
    tuned = make_detector(cs.target) if isinstance(cs.target, CharucoTarget) else None
    default = make_detector(cs.target, tuned=False) if isinstance(cs.target, CharucoTarget) else None
    out = Detections()
    for cam in cameras or cs.cameras:
        out.by_camera[cam] = []
        w, h = cs.image_sizes[cam]
        for view in cs.views:
            path = cs.image_path(cam, view.id)
            img = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
            if img is None:
                raise CaptureSetError(f"{path}: not a readable image")
            if img.shape != (h, w):
                raise CaptureSetError(
                    f"{path}: image is {img.shape[1]}x{img.shape[0]} but capture.yaml says camera "
                    f"{cam!r} is {w}x{h}"
                )
            ids, pts = detect_image(cast(NDArray[np.uint8], img), cs.target, default)
            if tuned is not None:
                # the tuned detector runs where OpenCV's defaults leave the view unusable (a board partly
                # seen); elsewhere the default corners, the most precise, are kept (and the time saved)
                n_default = len(ids)
                if n_default < min_corners:
                    ids, pts = detect_image(cast(NDArray[np.uint8], img), cs.target, tuned)
                out.corner_counts[(cam, view.id)] = (n_default, len(ids))
            if progress is not None:
                progress(1)
            if len(ids) == 0:
                out.skipped.append(Skipped(cam, view.id, "board not found"))
                continue
            if len(ids) < min_corners:
                out.skipped.append(Skipped(cam, view.id, f"only {len(ids)} corners (< {min_corners})"))
                continue
            out.by_camera[cam].append(Detection(cam, view.id, ids, pts, cs.target.corners[ids]))
    return out
