"""Chessboard and circle-grid targets as data, beside ChArUco (target.py), and their OpenCV detection.

Target frame (as ChArUco's): x along a row of the grid, y along a column, z into the board, so the
printed side faces -z and a camera looking at it sees x to the right of y turned clockwise. Point i sits
at row i // cols, column i % cols. These boards have no ids, so which corner is the origin is decided by
the image: a circle grid with `origin_marker` (one larger dot, as the ROS-Industrial "modified circle
grid") puts the origin at that dot; otherwise OpenCV's ordering is kept, which is ambiguous for a board
turned by 180 deg (90 deg for a square grid), so such a board must keep its rough orientation in view.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from functools import cached_property
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

from insertkit.calib.errors import TargetDefinitionError


@dataclass(frozen=True)
class ChessboardTarget:
    inner_cols: int = 9  # inner corners along a row (x)
    inner_rows: int = 6  # inner corners along a column (y)
    square_length: float = 0.025  # m

    def __post_init__(self) -> None:
        _check_grid("chessboard", self.inner_cols, self.inner_rows, "inner_cols", "inner_rows", 2)
        _check_positive("chessboard", "square_length", self.square_length)

    @property
    def kind(self) -> str:
        return "chessboard"

    @property
    def n_corners(self) -> int:
        return self.inner_cols * self.inner_rows

    @property
    def size_m(self) -> tuple[float, float]:
        return (self.inner_cols + 1) * self.square_length, (self.inner_rows + 1) * self.square_length

    @cached_property
    def corners(self) -> NDArray[np.float64]:
        """(n, 3) inner corners in the target frame, origin at the first inner corner."""
        return _grid_points(self.inner_rows, self.inner_cols, self.square_length, False)

    def image(self, px_per_square: int = 100, margin_px: int = 0) -> NDArray[np.uint8]:
        """The printable board; square (0, 0) at the top-left is black, the origin its inner corner."""
        nx, ny = self.inner_cols + 1, self.inner_rows + 1
        cells = (np.add.outer(np.arange(ny), np.arange(nx)) % 2 == 0).astype(np.uint8)
        img = np.where(np.kron(cells, np.ones((px_per_square, px_per_square), np.uint8)) > 0, 0, 255)
        return np.pad(img.astype(np.uint8), margin_px, constant_values=255)

    def to_dict(self) -> dict[str, Any]:
        return {"type": "chessboard", **asdict(self)}


@dataclass(frozen=True)
class CircleGridTarget:
    cols: int = 10  # dots along a row (x)
    rows: int = 10  # dots along a column (y)
    spacing: float = 0.0254  # m between neighbouring dot centres (a row's; asymmetric: see below)
    asymmetric: bool = False  # OpenCV's asymmetric grid: odd rows shifted by half the spacing
    origin_marker: bool = False  # one larger dot at a corner marks the origin (symmetric grids)
    dot_diameter: float = 0.0127  # m, for printing and rendering only

    def __post_init__(self) -> None:
        _check_grid("circle grid", self.cols, self.rows, "cols", "rows", 3)
        _check_positive("circle grid", "spacing", self.spacing)
        _check_positive("circle grid", "dot_diameter", self.dot_diameter)
        if self.origin_marker and self.asymmetric:
            raise TargetDefinitionError(
                "target.origin_marker: only symmetric circle grids have a larger origin dot; "
                "set asymmetric: false or origin_marker: false"
            )
        if self.dot_diameter >= self.spacing:
            raise TargetDefinitionError(
                f"target.dot_diameter {self.dot_diameter} m must be smaller than target.spacing "
                f"{self.spacing} m"
            )

    @property
    def kind(self) -> str:
        return "circle_grid"

    @property
    def n_corners(self) -> int:
        return self.cols * self.rows

    @property
    def size_m(self) -> tuple[float, float]:
        step_x = self.spacing * (2 if self.asymmetric else 1)
        return (self.cols + 1) * step_x, (self.rows + 1) * self.spacing

    @cached_property
    def corners(self) -> NDArray[np.float64]:
        """(n, 3) dot centres in the target frame (origin at the first dot; the marker dot if any)."""
        return _grid_points(self.rows, self.cols, self.spacing, self.asymmetric)

    def image(self, px_per_spacing: int = 100, margin_px: int = 0) -> NDArray[np.uint8]:
        """The printable grid (dark dots on white, the first dot one spacing in from the top-left)."""
        w_m, h_m = self.size_m
        s = px_per_spacing / self.spacing
        img = np.full((round(h_m * s), round(w_m * s)), 255, np.uint8)
        r = self.dot_diameter / 2 * s
        for i, (x, y, _) in enumerate(self.corners):
            big = 1.5 if (self.origin_marker and i == 0) else 1.0
            c = (round((x + self.spacing * (2 if self.asymmetric else 1)) * s * 16),
                 round((y + self.spacing) * s * 16))  # fmt: skip
            cv2.circle(img, c, round(r * big * 16), 0, -1, cv2.LINE_AA, shift=4)
        return np.pad(img, margin_px, constant_values=255)

    def to_dict(self) -> dict[str, Any]:
        return {"type": "circle_grid", **asdict(self)}


def _check_grid(what: str, nx: int, ny: int, kx: str, ky: str, least: int) -> None:
    if nx < least or ny < least:
        raise TargetDefinitionError(f"{what} target {kx} {nx} x {ky} {ny}: need at least {least} x {least}")


def _check_positive(what: str, key: str, v: float) -> None:
    if not (np.isfinite(v) and v > 0):
        raise TargetDefinitionError(f"{what} target.{key} {v!r}: must be a positive length in m")


def _grid_points(rows: int, cols: int, step: float, asymmetric: bool) -> NDArray[np.float64]:
    r, c = np.divmod(np.arange(rows * cols), cols)
    x = (2 * c + (r % 2)) * step if asymmetric else c * step
    return np.column_stack([x, r * step, np.zeros(rows * cols)]).astype(np.float64)


# --- detection -------------------------------------------------------------------------------------
def detect_chessboard(gray: NDArray[np.uint8], t: ChessboardTarget) -> NDArray[np.float64] | None:
    """(n, 2) inner corners in the target's order, or None when the whole board is not found."""
    flags = cv2.CALIB_CB_NORMALIZE_IMAGE | cv2.CALIB_CB_EXHAUSTIVE | cv2.CALIB_CB_ACCURACY
    ok, pts = cv2.findChessboardCornersSB(gray, (t.inner_cols, t.inner_rows), flags=flags)
    if not ok:
        return None
    grid = _right_handed(pts.reshape(t.inner_rows, t.inner_cols, 2).astype(np.float64))
    return _black_square_first(gray, grid).reshape(-1, 2)


def detect_circle_grid(gray: NDArray[np.uint8], t: CircleGridTarget) -> NDArray[np.float64] | None:
    """(n, 2) dot centres in the target's order, or None when the whole grid is not found (or, with
    `origin_marker`, no corner dot is clearly the largest)."""
    flags = cv2.CALIB_CB_ASYMMETRIC_GRID if t.asymmetric else cv2.CALIB_CB_SYMMETRIC_GRID
    ok, pts = cv2.findCirclesGrid(gray, (t.cols, t.rows), flags=flags)
    if not ok:  # the default grid finder sometimes loses a grid the clustering one finds, and vice versa
        ok, pts = cv2.findCirclesGrid(gray, (t.cols, t.rows), flags=flags | cv2.CALIB_CB_CLUSTERING)
    if not ok:
        return None
    grid = pts.reshape(t.rows, t.cols, 2).astype(np.float64)
    if t.origin_marker:
        marked = _marker_first(gray, grid)
        if marked is None:
            return None
        grid = marked
    elif not t.asymmetric:
        grid = _right_handed(grid)
    return grid.reshape(-1, 2)


def _handedness(grid: NDArray[np.float64]) -> float:
    """Sign of x-step cross y-step in the image: > 0 when the board's printed side faces the camera."""
    dx = grid[0, -1] - grid[0, 0]
    dy = grid[-1, 0] - grid[0, 0]
    return float(dx[0] * dy[1] - dx[1] * dy[0])


def _right_handed(grid: NDArray[np.float64]) -> NDArray[np.float64]:
    # a mirrored ordering would put the board behind the camera's view of its printed side
    return grid if _handedness(grid) > 0 else np.ascontiguousarray(grid[:, ::-1])


def _black_square_first(gray: NDArray[np.uint8], grid: NDArray[np.float64]) -> NDArray[np.float64]:
    """The right-handed ordering whose first corner has the black outer square (0, 0) beside it; a board
    whose square counts are both even or both odd looks the same turned by 180 deg and keeps OpenCV's."""
    good = []
    for g in _orderings(grid):
        if g.shape != grid.shape or _handedness(g) <= 0:
            continue
        outer = g[0, 0] + ((g[0, 0] - g[0, 1]) + (g[0, 0] - g[1, 0])) / 2  # centre of square (0, 0)
        x, y = round(float(outer[0])), round(float(outer[1]))
        if 0 <= x < gray.shape[1] and 0 <= y < gray.shape[0]:
            level = (float(gray.min()) + float(gray.max())) / 2
            if gray[y, x] < level:
                good.append(g)
    return np.ascontiguousarray(good[0]) if len(good) == 1 else grid


def _orderings(grid: NDArray[np.float64]) -> list[NDArray[np.float64]]:
    """The grid's orderings that keep its shape: flips of rows and columns, and transposes if square."""
    out = [grid, grid[::-1], grid[:, ::-1], grid[::-1, ::-1]]
    if grid.shape[0] == grid.shape[1]:
        out += [g.transpose(1, 0, 2) for g in out]
    return out


def _marker_first(gray: NDArray[np.uint8], grid: NDArray[np.float64]) -> NDArray[np.float64] | None:
    corners = [grid[0, 0], grid[0, -1], grid[-1, 0], grid[-1, -1]]
    spacing = float(np.median(np.linalg.norm(np.diff(grid, axis=1), axis=2)))
    areas = [_dot_area(gray, c, spacing) for c in corners]
    order = np.argsort(areas)[::-1]
    if not areas[order[0]] > 1.4 * areas[order[1]]:  # the marker dot has about twice the area
        return None
    origin = corners[order[0]]
    for g in _orderings(grid):
        if np.allclose(g[0, 0], origin) and _handedness(g) > 0:
            return np.ascontiguousarray(g)
    return None


def _dot_area(gray: NDArray[np.uint8], centre: NDArray[np.float64], spacing: float) -> float:
    """Pixels darker than the local mid-level in the dot's neighbourhood (half a spacing around it)."""
    r = max(int(spacing * 0.5), 2)
    x, y = round(float(centre[0])), round(float(centre[1]))
    patch = gray[max(y - r, 0) : y + r + 1, max(x - r, 0) : x + r + 1].astype(float)
    if patch.size == 0:
        return 0.0
    level = (patch.min() + patch.max()) / 2
    return float((patch < level).sum())
