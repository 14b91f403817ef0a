"""Ground truth of simulated capture sets (truth.yaml): read, write, and compare a calibration with it."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import yaml

from insertkit.calib.camera import CameraModel
from insertkit.calib.errors import CaptureSetError
from insertkit.calib.handeye import pose_error
from insertkit.transforms import Mat4, pose_from_dict, pose_to_dict

__all__ = ["compare", "load_truth", "pose_error", "truth_dict"]

TRUTH_FORMAT = "insertkit-capture-truth/1"


def truth_dict(cameras: dict[str, CameraModel], base_T_target: Mat4, extra: dict | None = None) -> dict:
    return {
        "format": TRUTH_FORMAT,
        "note": "what the renderer does (fx = fy = (H/2)/tan(fovy/2), cx = (W-1)/2, cy = (H-1)/2, no "
        "distortion); never read by `insertkit calibrate run`",
        "base_T_target": pose_to_dict(base_T_target),
        "cameras": {
            n: {
                "width": c.width,
                "height": c.height,
                "fx": float(c.fx),
                "fy": float(c.fy),
                "cx": float(c.cx),
                "cy": float(c.cy),
                "dist": [float(v) for v in c.dist],
                "tool_T_cam": pose_to_dict(c.tool_T_cam),
            }
            for n, c in cameras.items()
        },
        **(extra or {}),
    }


def load_truth(capture_dir: str | Path) -> tuple[dict[str, CameraModel], Mat4]:
    path = Path(capture_dir) / "truth.yaml"
    if not path.is_file():
        raise CaptureSetError(f"{path}: no ground truth (only simulated capture sets have one)")
    d = yaml.safe_load(path.read_text(encoding="utf-8"))
    if d.get("format") != TRUTH_FORMAT:
        raise CaptureSetError(f"{path}: format {d.get('format')!r}, expected {TRUTH_FORMAT!r}")
    cams = {
        n: CameraModel(
            n,
            c["width"],
            c["height"],
            c["fx"],
            c["fy"],
            c["cx"],
            c["cy"],
            tuple(c["dist"]),
            pose_from_dict(c["tool_T_cam"]),
        )
        for n, c in d["cameras"].items()
    }
    return cams, pose_from_dict(d["base_T_target"])


def compare(cameras: dict[str, CameraModel], truth: dict[str, CameraModel]) -> dict[str, dict[str, float]]:
    """Per camera: focal error (%), principal point error (px), tool_T_cam error (mm, deg)."""
    out = {}
    for n, c in cameras.items():
        t = truth[n]
        mm, deg = pose_error(c.tool_T_cam, t.tool_T_cam)
        out[n] = {
            "fx_err_pct": 100 * abs(c.fx - t.fx) / t.fx,
            "fy_err_pct": 100 * abs(c.fy - t.fy) / t.fy,
            "cx_err_px": abs(c.cx - t.cx),
            "cy_err_px": abs(c.cy - t.cy),
            "pp_err_px": float(np.hypot(c.cx - t.cx, c.cy - t.cy)),
            "tool_T_cam_err_mm": mm,
            "tool_T_cam_err_deg": deg,
        }
    return out
