"""A rendered capture set seen through a distorting lens: MuJoCo renders ideal pinhole images, so a set
with k3 or rational distortion is made by resampling each image through OpenCV's lens model (the camera's
true K kept). What the calibration must recover is then known exactly: the coefficients given here."""

from __future__ import annotations

import os
import shutil
from pathlib import Path
from typing import Any, cast

import cv2
import numpy as np
from numpy.typing import NDArray

from insertkit.calib.captureset import IMAGE_EXT


def lens_maps(
    size: tuple[int, int], K: NDArray[np.float64], dist: tuple[float, ...]
) -> tuple[NDArray[np.float32], NDArray[np.float32]]:
    """cv2.remap maps of a (width, height) image: each output (distorted) pixel samples the pinhole image
    where its ray lands."""
    w, h = size
    u, v = np.meshgrid(np.arange(w, dtype=np.float64), np.arange(h, dtype=np.float64))
    uv = np.stack([u.ravel(), v.ravel()], -1).reshape(-1, 1, 2)
    # the iterative inverse: OpenCV's default 5 iterations leave strong distortion visibly unconverged
    criteria = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 50, 1e-10)
    src = cv2.undistortPoints(uv, K, np.asarray(dist, dtype=float), None, None, K, criteria)
    maps = src.reshape(h, w, 2).astype(np.float32)
    return maps[..., 0], maps[..., 1]


def distort_capture_set(
    src: str | os.PathLike[str],
    dst: str | os.PathLike[str],
    lenses: dict[str, tuple[NDArray[np.float64], tuple[float, ...]]],
) -> Path:
    """Copy the capture set `src` to `dst` with each named camera's images distorted by its (K, dist)."""
    src, dst = Path(src), Path(dst)
    shutil.copytree(src, dst)
    for camera, (K, dist) in lenses.items():
        folder = dst / "images" / camera
        if not folder.is_dir():
            raise ValueError(f"{src}: no images of camera {camera!r}")
        maps = None  # one camera, one lens: the maps are computed once
        for p in sorted(folder.glob(f"*{IMAGE_EXT}")):
            img = cast(NDArray[Any], cv2.imread(str(p), cv2.IMREAD_UNCHANGED))  # globbed: it exists
            if maps is None:
                maps = lens_maps((img.shape[1], img.shape[0]), K, dist)
            cv2.imwrite(str(p), cv2.remap(img, *maps, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE))
    return dst
