"""Capture sets from what cells record: an image folder plus the robot's poses, in a convention the
caller names (never guessed from the numbers), written into the capture-set layout (captureset.py).

Pose sources: one file (CSV or whitespace text `id v1 v2 ...`, or YAML/JSON mapping id -> values or a
list of {id, pose}) or a folder of per-image YAML/JSON files named like the images. Values are either
a flat list in the convention's order or a mapping with the convention's key names.
"""

from __future__ import annotations

import fnmatch
import json
import os
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import yaml
from numpy.typing import NDArray

from insertkit.calib.captureset import SETUPS, CaptureWriter, staged_output_dir
from insertkit.calib.errors import CaptureSetError, PoseImageMismatchError
from insertkit.calib.target import Target
from insertkit.errors import quoted
from insertkit.transforms import Mat4, make_T, quat_wxyz_to_rot, so3_exp

# convention -> the value names, in order
CONVENTIONS: dict[str, tuple[str, ...]] = {
    "xyz_quat_wxyz": ("x", "y", "z", "qw", "qx", "qy", "qz"),
    "xyz_quat_xyzw": ("x", "y", "z", "qx", "qy", "qz", "qw"),
    "ur_rotvec": ("x", "y", "z", "rx", "ry", "rz"),  # UR's p[x, y, z, rx, ry, rz]: rotation vector in rad
    "matrix4x4": tuple(f"m{r}{c}" for r in range(4) for c in range(4)),  # row-major
}
UNITS = {"m": 1.0, "mm": 1e-3}
IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff")
POSE_SUFFIXES = (".yaml", ".yml", ".json")


@dataclass(frozen=True)
class ImportResult:
    out: Path
    camera: str
    image_size: tuple[int, int]
    ids: tuple[str, ...]


def _natural(s: str) -> list:
    return [int(t) if t.isdigit() else t for t in re.split(r"(\d+)", s)]


def pose_from_values(values: Any, convention: str, where: str, unit: float = 1.0) -> Mat4:
    """base_T_tcp from one pose's values in `convention` (a flat list or a mapping of its key names)."""
    if convention not in CONVENTIONS:
        raise CaptureSetError(f"--convention {quoted(convention)}: use one of {list(CONVENTIONS)}")
    names = CONVENTIONS[convention]
    if isinstance(values, dict):
        missing = [k for k in names if k not in values]
        extra = sorted(str(k) for k in values if k not in names)
        if missing or extra:
            raise CaptureSetError(
                f"{where}: keys {quoted(sorted(map(str, values)))} do not match --convention {convention} "
                f"(needs {list(names)}; missing {missing}, unexpected {extra})"
            )
        values = [values[k] for k in names]
    try:
        v = np.asarray(values, dtype=float).reshape(-1)
    except (TypeError, ValueError, OverflowError):
        raise CaptureSetError(f"{where}: pose values {quoted(values)} are not numbers") from None
    if v.size != len(names):
        raise CaptureSetError(
            f"{where}: {v.size} value(s), but --convention {convention} has {len(names)} ({' '.join(names)})"
        )
    if not np.isfinite(v).all():
        raise CaptureSetError(f"{where}: pose values must be finite, got {v.tolist()}")
    if convention == "matrix4x4":
        T = v.reshape(4, 4).copy()
        R = T[:3, :3]
        if not np.allclose(T[3], [0, 0, 0, 1]) or not np.allclose(R.T @ R, np.eye(3), atol=1e-4):
            raise CaptureSetError(
                f"{where}: not a rigid 4x4 transform (last row 0 0 0 1, orthonormal rotation)"
            )
        if np.linalg.det(R) < 0:
            raise CaptureSetError(f"{where}: the rotation is a reflection (det < 0)")
        T[:3, 3] *= unit
        return T
    xyz = v[:3] * unit
    if convention == "ur_rotvec":
        return make_T(so3_exp(v[3:6]), xyz)
    q = dict(zip(names[3:], v[3:], strict=True))
    wxyz = np.array([q["qw"], q["qx"], q["qy"], q["qz"]])
    norm = float(np.linalg.norm(wxyz))
    if abs(norm - 1.0) > 1e-3:
        raise CaptureSetError(
            f"{where}: quaternion {v[3:].tolist()} is not a unit quaternion (norm {norm:.4f})"
        )
    return make_T(quat_wxyz_to_rot(wxyz / norm), xyz)


def _load(path: Path) -> Any:
    try:
        text = path.read_text(encoding="utf-8")
        return json.loads(text) if path.suffix == ".json" else yaml.safe_load(text)
    except (UnicodeDecodeError, ValueError, yaml.YAMLError) as exc:
        raise CaptureSetError(
            f"{path}: not readable as {path.suffix[1:]} ({exc.__class__.__name__})"
        ) from None


def _excluded(name: str, patterns: tuple[str, ...]) -> bool:
    return any(fnmatch.fnmatch(name, p) for p in patterns)


def read_pose_values(path: Path, exclude: tuple[str, ...] = ()) -> dict[str, Any]:
    """id -> raw values, from a pose file or a folder of per-image pose files."""
    if path.is_dir():
        files = sorted(
            p for p in path.iterdir() if p.suffix.lower() in POSE_SUFFIXES and not _excluded(p.name, exclude)
        )
        if not files:
            raise CaptureSetError(f"{path}: no pose files ({', '.join(POSE_SUFFIXES)}) in this folder")
        return {p.stem: _load(p) for p in files}
    if not path.is_file():
        raise CaptureSetError(f"{path}: no such pose file or folder")
    if path.suffix.lower() in POSE_SUFFIXES:
        d = _load(path)
        if isinstance(d, dict) and set(d) == {"poses"}:
            d = d["poses"]
        if isinstance(d, list):
            out: dict[str, Any] = {}
            for i, e in enumerate(d):
                if not isinstance(e, dict) or "id" not in e or "pose" not in e:
                    raise CaptureSetError(f"{path}: entry [{i}] must be {{id: <image name>, pose: [...]}}")
                _once(out, str(e["id"]), e["pose"], f"{path} entry [{i}]")
            return out
        if isinstance(d, dict):
            return {str(k): v for k, v in d.items()}
        raise CaptureSetError(f"{path}: expected a mapping id -> pose or a list of {{id, pose}}")
    out = {}
    try:
        lines = path.read_text(encoding="utf-8").splitlines()
    except UnicodeDecodeError:
        raise CaptureSetError(f"{path}: not a text pose file") from None
    for n, line in enumerate(lines, 1):
        parts = [p for p in re.split(r"[,\s;]+", line.strip()) if p]
        if not parts or parts[0].startswith("#"):
            continue
        if n == 1 and not _is_number(parts[1] if len(parts) > 1 else "x"):
            continue  # a header line
        _once(out, parts[0], parts[1:], f"{path} line {n}")
    return out


def _once(out: dict[str, Any], key: str, value: Any, where: str) -> None:
    if key in out:
        raise CaptureSetError(f"{where}: pose id {quoted(key)} appears twice; one pose per image")
    out[key] = value


def _is_number(s: str) -> bool:
    try:
        float(s)
    except ValueError:
        return False
    return True


def import_capture_set(
    images: str | os.PathLike[str],
    poses: str | os.PathLike[str],
    convention: str,
    target: Target,
    out: str | os.PathLike[str],
    camera: str = "camera",
    setup: str = "eye_in_hand",
    translation_unit: str = "m",
    overwrite: bool = False,
    exclude: tuple[str, ...] = (),
) -> ImportResult:
    """Write a capture set from an image folder and a pose source; every mismatch is named. `exclude`
    (glob patterns of file names) leaves out other files of the folders, e.g. a config beside the poses."""
    images, poses = Path(images), Path(poses)
    if convention not in CONVENTIONS:
        raise CaptureSetError(f"--convention {quoted(convention)}: use one of {list(CONVENTIONS)}")
    if setup not in SETUPS:
        raise CaptureSetError(f"--setup {quoted(setup)}: use one of {list(SETUPS)}")
    if translation_unit not in UNITS:
        raise CaptureSetError(f"--translation-unit {quoted(translation_unit)}: use one of {list(UNITS)}")
    if not images.is_dir():
        raise CaptureSetError(f"{images}: no such image folder")
    files: dict[str, Path] = {}
    for p in sorted(images.iterdir()):
        if p.suffix.lower() not in IMAGE_SUFFIXES or _excluded(p.name, exclude):
            continue
        if p.stem in files:
            raise CaptureSetError(
                f"{images}: {files[p.stem].name} and {p.name} are both image {quoted(p.stem)}; keep one"
            )
        files[p.stem] = p
    if not files:
        raise CaptureSetError(f"{images}: no images ({', '.join(IMAGE_SUFFIXES)})")
    raw = read_pose_values(poses, exclude)
    no_pose = sorted(set(files) - set(raw), key=_natural)
    no_image = sorted(set(raw) - set(files), key=_natural)
    if no_pose or no_image:
        parts = ([f"image(s) without a pose: {', '.join(no_pose)}"] if no_pose else []) + (
            [f"pose(s) without an image: {', '.join(no_image)}"] if no_image else []
        )
        raise PoseImageMismatchError(f"{images} and {poses} do not match: " + "; ".join(parts))
    ids = sorted(files, key=_natural)
    base_T_tcp = {
        i: pose_from_values(raw[i], convention, f"{poses} pose {i!r}", UNITS[translation_unit]) for i in ids
    }
    imgs: dict[str, NDArray[Any]] = {}
    sizes: dict[tuple[int, int], list[str]] = {}
    for i in ids:
        img = cv2.imread(str(files[i]), cv2.IMREAD_COLOR)
        if img is None:
            raise CaptureSetError(f"{files[i]}: not a readable image")
        imgs[i] = img
        sizes.setdefault((img.shape[1], img.shape[0]), []).append(i)
    if len(sizes) > 1:
        desc = "; ".join(f"{w}x{h}: {', '.join(v[:8])}" for (w, h), v in sizes.items())
        raise CaptureSetError(f"{images}: images of different sizes ({desc}); one camera has one size")
    source = {"kind": "import", "images": str(images), "poses": str(poses), "convention": convention}
    return write_imported(out, overwrite, target, camera, setup, ids, base_T_tcp, imgs, source)


def write_imported(
    out: str | os.PathLike[str],
    overwrite: bool,
    target: Target,
    camera: str,
    setup: str,
    ids: list[str],
    base_T_tcp: dict[str, Mat4],
    images_bgr: dict[str, np.ndarray],
    source: dict[str, Any],
) -> ImportResult:
    """One camera's images (BGR, one size) and poses written as a capture set (staged, then renamed)."""
    h, w = images_bgr[ids[0]].shape[:2]
    with staged_output_dir(out, overwrite) as staging:
        writer = CaptureWriter(staging, target, {camera: (w, h)}, setup)
        for i in ids:
            writer.add(i, base_T_tcp[i], {camera: images_bgr[i][..., ::-1]})  # the writer takes RGB
        writer.write_meta({"source": source})
    return ImportResult(Path(out), camera, (w, h), tuple(ids))
