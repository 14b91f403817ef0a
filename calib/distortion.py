"""Which lens distortion model the data supports, judged by held-out reprojection (not the fit's own
residual, which always falls as coefficients are added): k-fold over views, each fold's intrinsics from
cv2.calibrateCamera on the other views, the held-out views' poses by PnP with them, their RMS compared.

Models (camera.DISTORTION_TERMS): plumb_bob (k1 k2 p1 p2), k3 (+ k3), and OpenCV's rational model
(k1-k6, p1 p2). `calibrate run --distortion auto` solves with the winner; otherwise the comparison is
reported beside the model asked for.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from insertkit.calib.detect import Detection
from insertkit.calib.intrinsics import MODEL_FLAGS

MODELS = MODEL_FLAGS  # in order of complexity
MIN_GAIN = 0.02  # a richer model must lower the held-out RMS by 2 % to win (else the simpler one stays)


@dataclass(frozen=True)
class DistortionChoice:
    """The held-out comparison of one camera; `gain` is the winner's held-out RMS drop against plumb_bob."""

    held_out_rms_px: dict[str, float]  # model -> held-out RMS over all folds
    fit_rms_px: dict[str, float]  # model -> RMS of the fit on all views (for contrast)
    winner: str
    folds: int

    @property
    def gain(self) -> float:
        base = self.held_out_rms_px["plumb_bob"]
        return float(1.0 - self.held_out_rms_px[self.winner] / base) if base > 0 else 0.0


def _held_out_rms(
    train: list[Detection], test: list[Detection], size: tuple[int, int], flags: int
) -> tuple[float, int]:
    obj = [d.object_points.astype(np.float32) for d in train]
    img = [d.image_points.astype(np.float32) for d in train]
    _, K, dist, _, _ = cv2.calibrateCamera(obj, img, size, None, None, flags=flags)
    sq, n = 0.0, 0
    for d in test:
        o, i = d.object_points.astype(np.float64), d.image_points.astype(np.float64)
        ok, rv, tv = cv2.solvePnP(o, i, K, dist, flags=cv2.SOLVEPNP_IPPE)
        if not ok:
            continue
        rv, tv = cv2.solvePnPRefineLM(o, i, K, dist, rv, tv)
        uv, _ = cv2.projectPoints(o, rv, tv, K, dist)
        sq += float(((uv.reshape(-1, 2) - i) ** 2).sum())
        n += len(i)
    return sq, n


def choose_distortion(
    detections: list[Detection], image_size: tuple[int, int], folds: int = 5
) -> DistortionChoice:
    """Held-out reprojection RMS of each model over `folds` folds of the views; the simplest model
    within MIN_GAIN of the best wins."""
    dets = list(detections)
    folds = max(2, min(folds, len(dets)))
    groups = [dets[i::folds] for i in range(folds)]
    held, fit = {}, {}
    for name, flags in MODELS.items():
        sq, n = 0.0, 0
        for k in range(folds):
            train = [d for j, g in enumerate(groups) if j != k for d in g]
            a, b = _held_out_rms(train, groups[k], image_size, flags)
            sq, n = sq + a, n + b
        held[name] = float(np.sqrt(sq / max(n, 1)))
        obj = [d.object_points.astype(np.float32) for d in dets]
        img = [d.image_points.astype(np.float32) for d in dets]
        fit[name] = float(cv2.calibrateCamera(obj, img, image_size, None, None, flags=flags)[0])
    winner = "plumb_bob"
    for name in MODELS:  # in order of complexity: a richer model must beat the current winner clearly
        if held[name] < held[winner] * (1 - MIN_GAIN):
            winner = name
    return DistortionChoice(held, fit, winner, folds)
