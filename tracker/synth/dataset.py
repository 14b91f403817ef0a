"""Rendered training data for the keypoint network: crops of wrist views with their visible keypoints.

Per random trial (``board.config.random_trial``: random layout, target and plug) the workcell is built once
and its lighting and part colours are randomized (light intensities and directions, headlight, per-part RGB
gains); then the arm is teleported to a few poses (mostly near a random port's mouth at 1-8 cm standoff with
lateral and rotational jitter, sometimes the home pose) and the three views are rendered at full resolution
with depth. Keypoint labels are the oracle's visible projections (depth-tested), exact to float precision.

Each view gives ``crop`` x ``crop`` samples at several scales, always with the pixel mapping
``u_s = (u + 0.5) * s - 0.5``:

* scale 1 (full resolution) around the target port, jittered: what the fine stage sees;
* scale 1/8 (the whole view downscaled, a random window of it): what the coarse stage sees;
* scales 1/2 and 1/4 around a random visible keypoint, so the network sees every scale in between.

Samples are written as numbered ``.npz`` shards (``tracker/shards.py``, atomic writes), so generation can be interrupted and
resumed (``generate(..., resume=True)`` skips shards already on disk).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import cast

import cv2
import numpy as np
from numpy.typing import NDArray

from insertkit.board.config import random_trial
from insertkit.calib.camera import CAMERA_NAMES
from insertkit.sim.workcell import Workcell
from insertkit.tracker.keypoints import type_index
from insertkit.tracker.oracle import visible_projection
from insertkit.tracker.scene import scene_keypoints
from insertkit.tracker.shards import Sample, read_shard, write_shard
from insertkit.tracker.synth.scenes import go_home, jittered, make_cell, render_views, standoff_tcp, teleport

COARSE_SCALE = 1 / 8


@dataclass(frozen=True)
class DatasetConfig:
    trials_per_shard: int = 10
    poses_per_trial: int = 3
    crop: int = 128
    fine_crops: int = 2  # per view, around the target port
    home_fraction: float = 0.1
    standoff_range: tuple[float, float] = (0.01, 0.08)
    lateral_sigma: float = 0.004  # m
    rot_sigma: float = 0.03  # rad
    fine_jitter_px: float = 28.0


def randomize_appearance(cell: Workcell, rng: np.random.Generator) -> None:
    """Lights, headlight and part colours of the compiled model, in place (no MJCF edits)."""
    m = cell.model
    base_diffuse = m.light_diffuse.copy()
    m.light_diffuse[:] = np.clip(base_diffuse * rng.uniform(0.6, 1.4, (m.nlight, 1)), 0, 1)
    d = m.light_dir + rng.normal(0, 0.25, m.light_dir.shape)
    m.light_dir[:] = d / np.linalg.norm(d, axis=1, keepdims=True)
    m.vis.headlight.ambient[:] = np.clip(0.35 * rng.uniform(0.6, 1.4), 0, 1)
    m.vis.headlight.diffuse[:] = np.clip(0.5 * rng.uniform(0.6, 1.4), 0, 1)
    gains = rng.uniform(0.85, 1.15, (m.ngeom, 3))
    m.geom_rgba[:, :3] = np.clip(m.geom_rgba[:, :3] * gains, 0, 1)


def _crop(image: NDArray[np.uint8], scale: float, center: NDArray[np.float64], size: int):
    """A ``size`` window of ``image`` resized by ``scale``, centred near ``center`` (full-res pixels).

    Returns the crop and (x0, y0) of its top-left pixel in the scaled image."""
    if scale != 1.0:
        h, w = image.shape[:2]
        image = cast(
            NDArray[np.uint8],
            cv2.resize(image, (round(w * scale), round(h * scale)), interpolation=cv2.INTER_AREA),
        )
    h, w = image.shape[:2]
    cs = (center + 0.5) * scale - 0.5
    x0 = int(np.clip(round(cs[0] - size / 2), 0, max(0, w - size)))
    y0 = int(np.clip(round(cs[1] - size / 2), 0, max(0, h - size)))
    out = np.zeros((size, size, 3), np.uint8)
    patch = image[y0 : y0 + size, x0 : x0 + size]
    out[: patch.shape[0], : patch.shape[1]] = patch
    return out, x0, y0


def crop_labels(uv: NDArray[np.float64], types: NDArray[np.int64], scale: float, x0: int, y0: int, size: int):
    p = (uv + 0.5) * scale - 0.5 - np.array([x0, y0])
    inside = np.all((p >= -0.5) & (p <= size - 0.5), axis=1)
    return types[inside].astype(np.int16), p[inside].astype(np.float32)


def view_samples(
    image: NDArray[np.uint8],
    uv: NDArray[np.float64],
    types: NDArray[np.int64],
    target_uv: NDArray[np.float64],
    rng: np.random.Generator,
    config: DatasetConfig,
) -> list[Sample]:
    out: list[Sample] = []
    size = config.crop
    plans: list[tuple[float, NDArray[np.float64]]] = []
    if len(target_uv):
        c = target_uv.mean(0)
        for _ in range(config.fine_crops):
            plans.append((1.0, c + rng.normal(0, config.fine_jitter_px, 2)))
    h, w = image.shape[:2]
    plans.append((COARSE_SCALE, np.array([w / 2, h / 2]) + rng.uniform(-1, 1, 2) * np.array([w, h]) * 0.1))
    for s in (0.5, 0.25):
        c = uv[rng.integers(len(uv))] if len(uv) else np.array([w / 2, h / 2])
        plans.append((s, c + rng.normal(0, 40, 2)))
    for s, c in plans:
        img, x0, y0 = _crop(image, s, c, size)
        t, p = crop_labels(uv, types, s, x0, y0, size)
        out.append(Sample(img, t, p))
    return out


def scene_samples(trial_seed: int, config: DatasetConfig) -> list[Sample]:
    """All samples of one random trial (its layout, appearance and arm poses come from ``trial_seed``)."""
    rng = np.random.default_rng(trial_seed)
    trial = random_trial(rng)
    cell = make_cell(trial, seed=trial_seed)
    try:
        randomize_appearance(cell, rng)
        scene = scene_keypoints(trial.board)
        tid = type_index()
        types = np.array([tid[n].index for n in scene.names])
        ports = sorted(cell.spec.ports)
        out: list[Sample] = []
        for _ in range(config.poses_per_trial):
            module, port = ports[rng.integers(len(ports))]
            if rng.random() < config.home_fraction:
                go_home(cell)
            else:
                so = rng.uniform(*config.standoff_range)
                T = standoff_tcp(cell, so, module, port)
                T = jittered(T, rng, config.lateral_sigma, config.rot_sigma)
                try:
                    teleport(cell, T)
                except Exception:  # unreachable pose: skip it
                    continue
            views = render_views(cell, depth=True)
            assert views.depth is not None  # rendered with depth
            for name in CAMERA_NAMES:
                cam = cell.spec.cameras[name]
                uv, vis = visible_projection(cam, views.world_T_tcp, scene.world_p, views.depth[name])
                target = np.array([i == module for i in scene.instances]) & vis
                if module.startswith("nic_card"):  # the chosen port's mouth and cage, not the card's edge
                    target &= np.array([f"/{port}_" in n for n in scene.names])
                out.extend(view_samples(views.rgb[name], uv[vis], types[vis], uv[target], rng, config))
        return out
    finally:
        cell.close()


def generate(
    out: Path,
    shards: int,
    seed: int,
    config: DatasetConfig | None = None,
    progress: Callable[[int, int], None] | None = None,
) -> list[Path]:
    """Shards ``out/shard_XXXXX.npz``; shard k uses trial seeds ``seed * 100003 + k * trials + i``."""
    config = config or DatasetConfig()
    out.mkdir(parents=True, exist_ok=True)
    paths = []
    for k in range(shards):
        path = out / f"shard_{k:05d}.npz"
        if not path.exists():
            samples: list[Sample] = []
            for i in range(config.trials_per_shard):
                samples += scene_samples(seed * 100003 + k * config.trials_per_shard + i, config)
            write_shard(path, samples)
        paths.append(path)
        if progress is not None:
            progress(k + 1, shards)
    return paths


__all__ = [
    "COARSE_SCALE",
    "DatasetConfig",
    "Sample",
    "generate",
    "randomize_appearance",
    "read_shard",
    "scene_samples",
    "write_shard",
]
