"""What a keypoint detector hands the tracker: per camera, typed keypoints with pixels and confidences.

A detection names a keypoint *type* (a catalogue name, ``tracker/keypoints.py``), never a component
instance: which card a detected mouth corner belongs to is the tracker's job. Pixels follow the OpenCV
convention of the camera model (pixel centres at integer coordinates) at the calibrated image size.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from insertkit.tracker.errors import DetectionError
from insertkit.tracker.keypoints import type_index


@dataclass(frozen=True)
class Detection:
    """Keypoints found in one camera's image.

    ``sigma_px`` is the detector's 1-sigma pixel uncertainty per keypoint (the projection factor's noise);
    ``confidence`` in [0, 1] ranks detections. ``instance`` is optional ground truth (oracle only) for
    diagnostics; the tracker never reads it.
    """

    camera: str
    names: tuple[str, ...]
    uv: NDArray[np.float64]  # (N, 2) pixels
    confidence: NDArray[np.float64]  # (N,)
    sigma_px: NDArray[np.float64]  # (N,)
    instance: tuple[str, ...] | None = field(default=None, compare=False)

    def __post_init__(self) -> None:
        names = tuple(self.names)
        n = len(names)
        uv = np.asarray(self.uv, dtype=float).reshape(n, 2)
        conf = np.asarray(self.confidence, dtype=float).reshape(n)
        sig = np.broadcast_to(np.asarray(self.sigma_px, dtype=float), (n,)).copy()
        if not np.all(np.isfinite(uv)):
            raise DetectionError(f"detection for camera {self.camera!r}: pixel coordinates must be finite")
        if np.any(sig <= 0) or not np.all(np.isfinite(sig)):
            raise DetectionError(f"detection for camera {self.camera!r}: sigma_px must be finite and > 0")
        known = type_index()
        bad = [m for m in names if m not in known]
        if bad:
            raise DetectionError(
                f"detection for camera {self.camera!r}: unknown keypoint names {bad[:3]}; "
                f"names come from insertkit.tracker.keypoints.catalog() (e.g. {next(iter(known))!r})"
            )
        object.__setattr__(self, "names", names)
        object.__setattr__(self, "uv", uv)
        object.__setattr__(self, "confidence", conf)
        object.__setattr__(self, "sigma_px", sig)
        if self.instance is not None:
            object.__setattr__(self, "instance", tuple(self.instance))

    def __len__(self) -> int:
        return len(self.names)

    @property
    def type_ids(self) -> NDArray[np.int64]:
        idx = type_index()
        return np.array([idx[m].index for m in self.names], dtype=np.int64)

    @classmethod
    def empty(cls, camera: str) -> Detection:
        return cls(camera, (), np.zeros((0, 2)), np.zeros(0), np.ones(0))

    def subset(self, keep: NDArray[np.bool_] | Iterable[int]) -> Detection:
        idx = (
            np.flatnonzero(np.asarray(keep))
            if np.asarray(keep).dtype == bool
            else np.asarray(list(keep), int)
        )
        return Detection(
            self.camera,
            tuple(self.names[i] for i in idx),
            self.uv[idx],
            self.confidence[idx],
            self.sigma_px[idx],
            None if self.instance is None else tuple(self.instance[i] for i in idx),
        )

    def to_json(self) -> dict:
        out = {
            "camera": self.camera,
            "names": list(self.names),
            "uv": self.uv.tolist(),
            "confidence": self.confidence.tolist(),
            "sigma_px": self.sigma_px.tolist(),
        }
        if self.instance is not None:
            out["instance"] = list(self.instance)
        return out

    @classmethod
    def from_json(cls, d: Mapping) -> Detection:
        return cls(
            d["camera"],
            tuple(d["names"]),
            np.asarray(d["uv"], float).reshape(-1, 2),
            np.asarray(d["confidence"], float),
            np.asarray(d["sigma_px"], float),
            tuple(d["instance"]) if "instance" in d else None,
        )


__all__ = ["Detection"]
