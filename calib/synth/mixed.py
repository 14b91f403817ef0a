"""A simulated mixed capture set: the three wrist cameras (eye-in-hand, a ChArUco board fixed in the cell)
and a static camera on the enclosure (eye-to-hand, a plate of the same definition on the tool) in one
set, as a cell that records both in one session writes it: one pose list, one image per camera per pose,
`setup` per camera. It is the two simulated captures (capture.py, eye_to_hand.py) merged; at a pose of
the other session a camera's frame is blank (it saw no target), which detection skips by name.

Truths: `truth/eye_in_hand/truth.yaml` (truth.load_truth) and `truth/eye_to_hand/truth.yaml`
(eye_to_hand.load_eye_to_hand_truth), each read with its own loader."""

from __future__ import annotations

import os
import shutil
import tempfile
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import cast

import cv2
import numpy as np
from numpy.typing import NDArray

from insertkit.calib.captureset import CaptureWriter, load_capture_set, staged_output_dir
from insertkit.calib.synth.capture import SimCaptureOptions, capture_sim
from insertkit.calib.synth.eye_to_hand import CAMERA, EyeToHandOptions, capture_eye_to_hand
from insertkit.calib.target import CharucoTarget

WRIST_PREFIX, STATIC_PREFIX = "w", "s"  # view ids of the two sessions: w0000..., s0000...


@dataclass(frozen=True)
class MixedCaptureOptions:
    # one target definition for the fixed board and the tool plate (capture.yaml has one target)
    target: CharucoTarget = field(default_factory=lambda: CharucoTarget(8, 6, 0.02, 0.015, "DICT_4X4_50"))
    wrist: SimCaptureOptions = field(default_factory=lambda: SimCaptureOptions(n_views=12, scale=0.5))
    static: EyeToHandOptions = field(default_factory=lambda: EyeToHandOptions(n_views=12))


def capture_mixed(
    out: str | os.PathLike[str],
    seed: int,
    options: MixedCaptureOptions | None = None,
    overwrite: bool = False,
) -> Path:
    """Render both sessions and write them as one capture set at `out` (nothing half-written)."""
    opt = options or MixedCaptureOptions()
    with tempfile.TemporaryDirectory(prefix="insertkit-mixed-") as tmp:
        wrist_dir, static_dir = Path(tmp) / "wrist", Path(tmp) / "static"
        capture_sim(wrist_dir, seed, replace(opt.wrist, target=opt.target))
        capture_eye_to_hand(static_dir, seed, replace(opt.static, target=opt.target))
        wrist, static = load_capture_set(wrist_dir), load_capture_set(static_dir)
        sizes = {**wrist.image_sizes, **static.image_sizes}
        setup = {**dict.fromkeys(wrist.cameras, "eye_in_hand"), CAMERA: "eye_to_hand"}
        with staged_output_dir(out, overwrite) as staging:
            writer = CaptureWriter(staging, opt.target, sizes, setup)
            for prefix, cs in ((WRIST_PREFIX, wrist), (STATIC_PREFIX, static)):
                for v in cs.views:
                    images = {c: _blank(sizes[c]) for c in sizes}
                    for c in cs.cameras:
                        bgr = cast(
                            NDArray[np.uint8], cv2.imread(str(cs.image_path(c, v.id)), cv2.IMREAD_COLOR)
                        )
                        images[c] = bgr[..., ::-1]
                    writer.add(prefix + v.id, v.base_T_tcp, images)
            writer.write_meta({"source": {"kind": "sim-mixed", "seed": int(seed)}})
            for name, src in (("eye_in_hand", wrist_dir), ("eye_to_hand", static_dir)):
                (staging / "truth" / name).mkdir(parents=True)
                shutil.copy(src / "truth.yaml", staging / "truth" / name / "truth.yaml")
    return Path(out)


def _blank(size: tuple[int, int]) -> np.ndarray:
    w, h = size
    return np.zeros((h, w, 3), np.uint8)
