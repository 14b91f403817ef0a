"""Validation-set definitions (``datasets/validation/<name>/set.yaml``): read and check them."""

from __future__ import annotations

import os
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import cast

import yaml

from insertkit.tracker.errors import TrackerError

FORMAT = "insertkit-validation/1"


class ValidationSetError(TrackerError, ValueError):
    """A validation-set definition is missing or malformed."""


@dataclass(frozen=True)
class OracleNoise:
    sigma_px: float = 0.5
    outlier_fraction: float = 0.0
    outlier_px: tuple[float, float] = (8.0, 80.0)
    dropout: float = 0.0


@dataclass(frozen=True)
class ValidationSet:
    name: str
    seed: int
    n: int
    plug: str = "mixed"
    standoff_m: float = 0.02
    frames: int = 4
    hover_pos_sigma_m: float = 0.0002
    hover_rot_sigma_rad: float = 0.0005
    camera_scale: float = 1.0
    image_noise_sigma: float = 2.0
    depth_noise_sigma_m: float = 0.0  # Gaussian noise per depth pixel (m) in what the ICP refinement gets
    oracle: OracleNoise = field(default_factory=OracleNoise)
    source: str = ""

    def with_(self, **kw) -> ValidationSet:
        return replace(self, **{k: v for k, v in kw.items() if v is not None})


def load_set(path: str | os.PathLike[str]) -> ValidationSet:
    """A folder holding ``set.yaml``, or the YAML file itself."""
    p = Path(path)
    f = p / "set.yaml" if p.is_dir() else p
    if not f.is_file():
        raise ValidationSetError(
            f"{path}: no validation set here (expected {f}); packaged sets go by name (`insertkit datasets`)"
        )
    try:
        d = yaml.safe_load(f.read_text(encoding="utf-8"))
    except yaml.YAMLError as exc:
        raise ValidationSetError(f"{f}: not valid YAML ({exc})") from None
    if not isinstance(d, dict) or d.get("format") != FORMAT:
        raise ValidationSetError(
            f"{f}: format {d.get('format') if isinstance(d, dict) else None!r}; expected {FORMAT!r}"
        )
    known = {k for k in ValidationSet.__dataclass_fields__ if k not in ("source",)} | {"format"}
    unknown = sorted(set(d) - known)
    if unknown:
        raise ValidationSetError(f"{f}: unknown keys {unknown}; known: {sorted(known - {'format'})}")
    for key in ("name", "seed", "n"):
        if key not in d:
            raise ValidationSetError(f"{f}: missing {key!r}")
    if d.get("plug", "mixed") not in ("sfp", "sc", "mixed"):
        raise ValidationSetError(f"{f}: plug {d['plug']!r}; use sfp, sc or mixed")
    o = d.get("oracle") or {}
    try:
        oracle = OracleNoise(
            float(o.get("sigma_px", 0.5)),
            float(o.get("outlier_fraction", 0.0)),
            cast(tuple[float, float], tuple(float(v) for v in o.get("outlier_px", (8.0, 80.0)))),
            float(o.get("dropout", 0.0)),
        )
        vs = ValidationSet(
            str(d["name"]),
            int(d["seed"]),
            int(d["n"]),
            str(d.get("plug", "mixed")),
            float(d.get("standoff_m", 0.02)),
            int(d.get("frames", 4)),
            float(d.get("hover_pos_sigma_m", 0.0002)),
            float(d.get("hover_rot_sigma_rad", 0.0005)),
            float(d.get("camera_scale", 1.0)),
            float(d.get("image_noise_sigma", 2.0)),
            float(d.get("depth_noise_sigma_m", 0.0)),
            oracle,
            str(f),
        )
    except (TypeError, ValueError) as exc:
        raise ValidationSetError(f"{f}: {exc}") from None
    if vs.n < 1 or vs.frames < 1:
        raise ValidationSetError(f"{f}: n and frames must be >= 1")
    if not vs.depth_noise_sigma_m >= 0:
        raise ValidationSetError(f"{f}: depth_noise_sigma_m {vs.depth_noise_sigma_m}; use a sigma >= 0 (m)")
    return vs


__all__ = ["OracleNoise", "ValidationSet", "ValidationSetError", "load_set"]
