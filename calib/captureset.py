"""Capture sets: the folder a calibration reads, from the simulator or from a real cell.

    DIR/
      capture.yaml          format, the target's definition, the cameras and their image sizes
      poses.yaml            one entry per capture: id and the robot's base_T_tcp at that capture
      images/<camera>/<id>.png
      truth.yaml            (synthetic sets only) the ground truth, never read by the calibration
      target.png            (optional) the board image, for printing

Poses are `{"xyz": [m], "quat_wxyz": [...]}` of the TCP in the robot's base frame (what the robot reports).
The docs page is docs/calibrate.md.
"""

from __future__ import annotations

import os
import shutil
import tempfile
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from insertkit.bounded_yaml import load_file
from insertkit.calib.errors import (
    CalibrationError,
    CaptureSetError,
    OutputExistsError,
    PoseImageMismatchError,
)
from insertkit.calib.target import Target, target_from_dict
from insertkit.errors import one_line, quoted
from insertkit.transforms import Mat4, pose_from_dict, pose_to_dict

FORMAT = "insertkit-capture/1"
IMAGE_EXT = ".png"
SETUPS = ("eye_in_hand", "eye_to_hand")
# capture.yaml's keys; `poses` is the writer's note on the pose convention, `source` where the set came from
META_KEYS = ("format", "target", "cameras", "setup", "poses", "source")


@dataclass(frozen=True)
class View:
    id: str
    base_T_tcp: Mat4


@dataclass(frozen=True)
class CaptureSet:
    root: Path
    target: Target
    image_sizes: dict[str, tuple[int, int]]  # camera -> (width, height)
    views: tuple[View, ...]
    meta: dict[str, Any]
    # camera -> eye_in_hand (on the wrist, the target fixed in the cell) or eye_to_hand (fixed in the
    # cell, the target on the tool)
    setup: dict[str, str] = field(default_factory=dict)

    @property
    def cameras(self) -> tuple[str, ...]:
        return tuple(self.image_sizes)

    def image_path(self, camera: str, view_id: str) -> Path:
        return self.root / "images" / camera / f"{view_id}{IMAGE_EXT}"

    def view(self, view_id: str) -> View:
        for v in self.views:
            if v.id == view_id:
                return v
        raise KeyError(view_id)


def _read_yaml(path: Path, what: str) -> Any:
    if not path.is_file():
        raise CaptureSetError(f"{path}: no such file; a capture set needs {what} (see docs/calibrate.md)")
    return load_file(path, CaptureSetError)


def _parse_pose(d: Any, where: str) -> Mat4:
    if not isinstance(d, dict) or set(d) != {"xyz", "quat_wxyz"}:
        raise CaptureSetError(f"{where}: expected {{xyz: [x, y, z], quat_wxyz: [w, x, y, z]}}, got {d!r}")
    xyz, q = np.asarray(d["xyz"], dtype=float), np.asarray(d["quat_wxyz"], dtype=float)
    if xyz.shape != (3,) or q.shape != (4,) or not (np.isfinite(xyz).all() and np.isfinite(q).all()):
        raise CaptureSetError(f"{where}: xyz needs 3 finite numbers and quat_wxyz 4, got {d!r}")
    if abs(np.linalg.norm(q) - 1.0) > 1e-3:
        raise CaptureSetError(
            f"{where}.quat_wxyz {q.tolist()} is not a unit quaternion (norm {np.linalg.norm(q):.4f})"
        )
    return pose_from_dict(d)


def load_capture_set(root: str | os.PathLike[str]) -> CaptureSet:
    """Read and check a capture set; every pose must have one image per camera and every image a pose.
    Any malformed value is a one-line CaptureSetError."""
    try:
        return _load_capture_set(Path(root))
    except CalibrationError:
        raise
    except (TypeError, ValueError, OverflowError, AttributeError, KeyError) as exc:
        # a value of the wrong shape or size where the checks above it expect another (a {} for a
        # number, a 400-digit integer)
        raise CaptureSetError(
            f"{root}: a malformed value ({type(exc).__name__}: {one_line(exc, 240)})"
        ) from None


def _load_capture_set(root: Path) -> CaptureSet:
    if not root.is_dir():
        raise CaptureSetError(f"{root}: no such capture-set folder")
    meta = _read_yaml(root / "capture.yaml", "capture.yaml (format, target, cameras)")
    if not isinstance(meta, dict):
        raise CaptureSetError(f"{root / 'capture.yaml'}: expected a mapping")
    if meta.get("format") != FORMAT:
        raise CaptureSetError(f"{root / 'capture.yaml'}: format {meta.get('format')!r}; expected {FORMAT!r}")
    unknown = sorted(str(k) for k in meta if k not in META_KEYS)
    if unknown:
        raise CaptureSetError(
            f"{root / 'capture.yaml'}: unknown key(s) {quoted(unknown)}; known: {list(META_KEYS)} (docs/calibrate.md)"
        )
    target = target_from_dict(meta.get("target"), "capture.yaml target")
    cams = meta.get("cameras")
    if not isinstance(cams, dict) or not cams:
        raise CaptureSetError(
            f"{root / 'capture.yaml'}: cameras must map each camera name to {{width: W, height: H}}"
        )
    sizes: dict[str, tuple[int, int]] = {}
    for name, c in cams.items():
        try:
            sizes[str(name)] = (int(c["width"]), int(c["height"]))
        except (TypeError, KeyError, ValueError):
            raise CaptureSetError(
                f"capture.yaml cameras.{name}: expected {{width: W, height: H}}, got {c!r}"
            ) from None
    setup = _parse_setup(meta.get("setup", "eye_in_hand"), sizes, root / "capture.yaml")
    poses = _read_yaml(root / "poses.yaml", "poses.yaml (the robot's base_T_tcp per capture)")
    entries = poses.get("poses") if isinstance(poses, dict) else None
    if not isinstance(entries, list):
        raise CaptureSetError(
            f"{root / 'poses.yaml'}: expected `poses: [{{id: ..., base_T_tcp: {{...}}}}, ...]`"
        )
    views, seen = [], set()
    for i, e in enumerate(entries):
        if not isinstance(e, dict) or "id" not in e or "base_T_tcp" not in e:
            raise CaptureSetError(
                f"poses.yaml poses[{i}]: expected {{id: ..., base_T_tcp: {{xyz, quat_wxyz}}}}"
            )
        vid = str(e["id"])
        if vid in seen:
            raise CaptureSetError(f"poses.yaml poses[{i}]: id {vid!r} appears twice")
        seen.add(vid)
        views.append(View(vid, _parse_pose(e["base_T_tcp"], f"poses.yaml poses[{i}] (id {vid}).base_T_tcp")))
    problems = []
    for cam in sizes:
        folder = root / "images" / cam
        if not folder.is_dir():
            problems.append(f"camera {cam!r}: folder images/{cam}/ is missing")
            continue
        on_disk = {p.stem for p in folder.glob(f"*{IMAGE_EXT}")}
        no_image = sorted(seen - on_disk)
        no_pose = sorted(on_disk - seen)
        if no_image:
            problems.append(f"camera {cam!r}: no image for pose id(s) {_short(no_image)}")
        if no_pose:
            problems.append(f"camera {cam!r}: image(s) {_short(no_pose)} have no entry in poses.yaml")
    if problems:
        raise PoseImageMismatchError(f"{root}: pose file and images do not match: " + "; ".join(problems))
    return CaptureSet(root, target, sizes, tuple(views), meta, setup)


def _parse_setup(value: Any, sizes: dict[str, tuple[int, int]], where: Path) -> dict[str, str]:
    """`setup: eye_in_hand | eye_to_hand` for every camera, or a mapping camera -> setup (a mix)."""
    per_cam = value if isinstance(value, dict) else dict.fromkeys(sizes, value)
    extra = sorted(str(c) for c in per_cam if c not in sizes)
    if extra:
        raise CaptureSetError(
            f"{where}: setup names camera(s) {quoted(extra)} that are not in cameras {list(sizes)}"
        )
    out = {}
    for cam in sizes:
        v = per_cam.get(cam, "eye_in_hand")
        if v not in SETUPS:
            raise CaptureSetError(f"{where}: setup {quoted(v)} for camera {cam!r}; use one of {list(SETUPS)}")
        out[cam] = v
    return out


def _short(ids: Sequence[str], n: int = 8) -> str:
    shown = ", ".join(ids[:n])
    return shown + (f" and {len(ids) - n} more" if len(ids) > n else "")


class CaptureWriter:
    """Writes a capture set into a staging folder; `finish()` renames it into place (nothing half-written)."""

    def __init__(
        self,
        staging: Path,
        target: Target,
        image_sizes: dict[str, tuple[int, int]],
        setup: str | dict[str, str] | None = None,
    ):
        self.dir = staging
        self.setup = setup
        self.target = target
        self.image_sizes = dict(image_sizes)
        self.views: list[View] = []
        for cam in image_sizes:
            (staging / "images" / cam).mkdir(parents=True, exist_ok=True)

    def add(self, view_id: str, base_T_tcp: Mat4, images: dict[str, np.ndarray]) -> None:
        import cv2

        if set(images) != set(self.image_sizes):
            raise ValueError(
                f"view {view_id}: images for {sorted(images)}, expected {sorted(self.image_sizes)}"
            )
        for cam, img in images.items():
            w, h = self.image_sizes[cam]
            if img.shape[:2] != (h, w):
                raise ValueError(
                    f"view {view_id} camera {cam}: image {img.shape[1]}x{img.shape[0]}, expected {w}x{h}"
                )
            bgr = img[..., ::-1] if img.ndim == 3 else img
            if not cv2.imwrite(str(self.dir / "images" / cam / f"{view_id}{IMAGE_EXT}"), bgr):
                raise OSError(f"could not write image {view_id} of camera {cam}")
        self.views.append(View(view_id, np.asarray(base_T_tcp, dtype=float)))

    def write_meta(self, extra: dict[str, Any] | None = None) -> None:
        meta = {
            "format": FORMAT,
            "target": self.target.to_dict(),
            "cameras": {c: {"width": w, "height": h} for c, (w, h) in self.image_sizes.items()},
            **({"setup": self.setup} if self.setup else {}),
            "poses": "poses.yaml: base_T_tcp = the TCP in the robot base frame (m, quaternion w x y z)",
            **(extra or {}),
        }
        (self.dir / "capture.yaml").write_text(yaml.safe_dump(meta, sort_keys=False), encoding="utf-8")
        poses = {"poses": [{"id": v.id, "base_T_tcp": pose_to_dict(v.base_T_tcp)} for v in self.views]}
        (self.dir / "poses.yaml").write_text(yaml.safe_dump(poses, sort_keys=False), encoding="utf-8")


@contextmanager
def staged_output_dir(out: str | os.PathLike[str], overwrite: bool = False) -> Iterator[Path]:
    """A temporary folder beside `out` that becomes `out` only when the block finishes without error."""
    out = Path(out)
    if out.exists() and not overwrite:
        raise OutputExistsError(f"{out} already exists; choose another --out or pass --overwrite")
    out.parent.mkdir(parents=True, exist_ok=True)
    staging = Path(tempfile.mkdtemp(prefix=f".{out.name}.", suffix=".partial", dir=out.parent))
    try:
        yield staging
        if out.exists():
            old = out.with_name(f".{out.name}.old")
            shutil.rmtree(old, ignore_errors=True)
            out.rename(old)
            staging.rename(out)
            shutil.rmtree(old, ignore_errors=True)
        else:
            staging.rename(out)
    except BaseException:
        shutil.rmtree(staging, ignore_errors=True)
        raise
