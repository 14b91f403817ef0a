"""Target detection over a capture set (OpenCV's CharucoDetector, findChessboardCornersSB,
findCirclesGrid); views without the board are skipped and listed with the reason."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import cv2
import numpy as np
from numpy.typing import NDArray

from insertkit.calib.captureset import CaptureSet
from insertkit.calib.errors import CaptureSetError
from insertkit.calib.grids import ChessboardTarget, CircleGridTarget, detect_chessboard, detect_circle_grid
from insertkit.calib.target import CharucoTarget, Target

MIN_CORNERS = 12  # a view with fewer detected corners is skipped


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

    def count(self, camera: str) -> int:
        return len(self.by_camera.get(camera, []))


def make_detector(target: CharucoTarget) -> cv2.aruco.CharucoDetector:
    params = cv2.aruco.DetectorParameters()
    params.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_SUBPIX
    return cv2.aruco.CharucoDetector(target.board(), cv2.aruco.CharucoParameters(), params)


def detect_image(
    image: NDArray[np.uint8],
    target: Target,
    detector: cv2.aruco.CharucoDetector | None = None,
) -> tuple[NDArray[np.int32], NDArray[np.float64]]:
    """Corner ids (N,) and pixel positions (N, 2) of the board in one image (N may be 0). Chessboards
    and circle grids are found whole or not at all; ids are then the target's point indices."""
    gray = cv2.cvtColor(image, cv2.COLOR_BGR2GRAY) if image.ndim == 3 else image
    if isinstance(target, ChessboardTarget | CircleGridTarget):
        find = detect_chessboard if isinstance(target, ChessboardTarget) else detect_circle_grid
        pts = find(gray, target)
        if pts is None:
            return np.zeros(0, np.int32), np.zeros((0, 2))
        return np.arange(len(pts), dtype=np.int32), pts
    det = detector or make_detector(target)
    corners, ids, _, _ = det.detectBoard(gray)
    if ids is None or len(ids) == 0:
        return np.zeros(0, np.int32), np.zeros((0, 2))
    return ids.reshape(-1).astype(np.int32), corners.reshape(-1, 2).astype(np.float64)


def detect_capture_set(
    cs: CaptureSet,
    min_corners: int = MIN_CORNERS,
    cameras: tuple[str, ...] | None = None,
    progress: Callable[[int], None] | None = None,
) -> Detections:
    """Detect the board in every image; a view with fewer than `min_corners` corners is skipped."""
    detector = make_detector(cs.target) if isinstance(cs.target, CharucoTarget) else None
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
            ids, pts = detect_image(img, cs.target, detector)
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
