"""Calibration targets: a ChArUco board as data (its definition travels inside each capture set);
chessboards and circle grids are in grids.py, and `target_from_dict` reads any of them.

Target frame (OpenCV's ChArUco convention): origin at the board's outer corner by marker 0's square,
x along the squares_x direction, y along squares_y (down in the printed image), z into the board, so the
printed side faces -z. Corner i of the chessboard grid sits at ((i % (nx - 1)) + 1, (i // (nx - 1)) + 1)
squares from the origin.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from functools import cached_property
from typing import Any, cast

import cv2
import numpy as np
from numpy.typing import NDArray

from insertkit.calib.errors import TargetDefinitionError
from insertkit.calib.grids import ChessboardTarget, CircleGridTarget
from insertkit.errors import quoted

DICTIONARIES = {name: getattr(cv2.aruco, name) for name in dir(cv2.aruco) if name.startswith("DICT_")}


@dataclass(frozen=True)
class CharucoTarget:
    squares_x: int = 12
    squares_y: int = 9
    square_length: float = 0.020  # m
    marker_length: float = 0.015  # m
    dictionary: str = "DICT_4X4_100"
    # Boards printed by OpenCV < 4.6 or calib.io with an even number of rows need the legacy layout.
    legacy_pattern: bool = False

    def __post_init__(self) -> None:
        if self.dictionary not in DICTIONARIES:
            raise TargetDefinitionError(
                f"target.dictionary {self.dictionary!r} is not an OpenCV ArUco dictionary; "
                f"use one of DICT_4X4_50, DICT_4X4_100, DICT_5X5_100, ..."
            )
        if self.squares_x < 3 or self.squares_y < 3:
            raise TargetDefinitionError(
                f"target squares {self.squares_x} x {self.squares_y}: need at least 3 x 3 squares"
            )
        if not 0 < self.marker_length < self.square_length:
            raise TargetDefinitionError(
                f"target.marker_length {self.marker_length} m must be positive and smaller than "
                f"target.square_length {self.square_length} m"
            )
        n_markers = (self.squares_x * self.squares_y) // 2
        size = cv2.aruco.getPredefinedDictionary(DICTIONARIES[self.dictionary]).bytesList.shape[0]
        if n_markers > size:
            raise TargetDefinitionError(
                f"target needs {n_markers} markers but {self.dictionary} has only {size}; "
                "pick a larger dictionary (e.g. DICT_4X4_100 or DICT_5X5_250)"
            )

    # --- geometry -------------------------------------------------------------------------------
    @property
    def kind(self) -> str:
        return "charuco"

    @property
    def n_corners(self) -> int:
        return (self.squares_x - 1) * (self.squares_y - 1)

    @property
    def size_m(self) -> tuple[float, float]:
        return self.squares_x * self.square_length, self.squares_y * self.square_length

    @cached_property
    def corners(self) -> NDArray[np.float64]:
        """(n_corners, 3) chessboard corners in the target frame, indexed by ChArUco corner id."""
        return np.asarray(self.board().getChessboardCorners(), dtype=np.float64).reshape(-1, 3)

    def board(self) -> cv2.aruco.CharucoBoard:
        d = cv2.aruco.getPredefinedDictionary(DICTIONARIES[self.dictionary])
        b = cv2.aruco.CharucoBoard(
            (self.squares_x, self.squares_y), self.square_length, self.marker_length, d
        )
        b.setLegacyPattern(self.legacy_pattern)
        return b

    def image(self, px_per_square: int = 100, margin_px: int = 0) -> NDArray[np.uint8]:
        """The printable board (grayscale); with no margin the image edges are the board's edges."""
        w = self.squares_x * px_per_square + 2 * margin_px
        h = self.squares_y * px_per_square + 2 * margin_px
        return cast(NDArray[np.uint8], self.board().generateImage((w, h), marginSize=margin_px, borderBits=1))

    # --- serialization --------------------------------------------------------------------------
    def to_dict(self) -> dict[str, Any]:
        return {"type": "charuco", **asdict(self)}

    @classmethod
    def from_dict(cls, d: Any, where: str = "target") -> CharucoTarget:
        if not isinstance(d, dict):
            raise TargetDefinitionError(f"{where}: expected a mapping with type: charuco, got {d!r}")
        if d.get("type", "charuco") != "charuco":
            raise TargetDefinitionError(f"{where}.type {d.get('type')!r}: only 'charuco' targets are known")
        fields = {k: v for k, v in d.items() if k != "type"}
        known = set(cls.__dataclass_fields__)
        unknown = sorted(set(fields) - known)
        if unknown:
            raise TargetDefinitionError(f"{where}: unknown field(s) {unknown}; known: {sorted(known)}")
        types = {"squares_x": int, "squares_y": int, "square_length": float, "marker_length": float}
        for key, typ in types.items():
            if key in fields:
                try:
                    fields[key] = typ(fields[key])
                except (TypeError, ValueError):
                    raise TargetDefinitionError(f"{where}.{key}: {fields[key]!r} is not a number") from None
        return cls(**fields)


Target = CharucoTarget | ChessboardTarget | CircleGridTarget
_GRID_TYPES: dict[str, type[ChessboardTarget] | type[CircleGridTarget]] = {
    "chessboard": ChessboardTarget,
    "circle_grid": CircleGridTarget,
}


def target_from_dict(d: Any, where: str = "target") -> Target:
    """Any target from its capture.yaml mapping (`type: charuco | chessboard | circle_grid`)."""
    kinds = ["charuco", *_GRID_TYPES]
    if not isinstance(d, dict):
        raise TargetDefinitionError(f"{where}: expected a mapping with type: one of {kinds}, got {quoted(d)}")
    kind = d.get("type", "charuco")
    if kind == "charuco":
        return CharucoTarget.from_dict(d, where)
    if kind not in _GRID_TYPES:
        raise TargetDefinitionError(f"{where}.type {quoted(kind)} is not known; use one of {kinds}")
    cls = _GRID_TYPES[kind]
    fields = {k: v for k, v in d.items() if k != "type"}
    known = set(cls.__dataclass_fields__)
    unknown = sorted(set(fields) - known)
    if unknown:
        raise TargetDefinitionError(
            f"{where}: unknown field(s) {quoted(unknown)} for {kind}; known: {sorted(known)}"
        )
    for key, f in cls.__dataclass_fields__.items():
        if key not in fields:
            continue
        typ = {"int": int, "float": float, "bool": bool}[cast(str, f.type)]  # postponed annotations: a str
        v = fields[key]
        if typ is bool and not isinstance(v, bool):
            raise TargetDefinitionError(f"{where}.{key}: {quoted(v)} is not true or false")
        if typ is not bool:
            try:
                fields[key] = typ(v)
            except (TypeError, ValueError, OverflowError):
                raise TargetDefinitionError(f"{where}.{key}: {quoted(v)} is not a number") from None
    return cls(**fields)
