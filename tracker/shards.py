"""The keypoint network's training data on disk, without the simulator: a ``Sample`` is one image crop
with its visible keypoints, and a shard is a numbered ``.npz`` of samples (written atomically). The
renderer that makes them is ``tracker/synth/dataset.py``; training (``tracker/train.py``) only reads them,
so it runs on shards from any source, a real cell's labelled crops included.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from insertkit.atomic import atomic_write


@dataclass
class Sample:
    image: NDArray[np.uint8]  # (crop, crop, 3)
    types: NDArray[np.int16]  # (K,)
    uv: NDArray[np.float32]  # (K, 2) crop pixels


def write_shard(path: Path, samples: list[Sample]) -> None:
    images = np.stack([s.image for s in samples])
    counts = np.array([len(s.types) for s in samples], np.int32)
    types = np.concatenate([s.types for s in samples]) if samples else np.zeros(0, np.int16)
    uv = np.concatenate([s.uv for s in samples]) if samples else np.zeros((0, 2), np.float32)
    atomic_write(path, lambda f: np.savez(f, images=images, counts=counts, types=types, uv=uv))


def read_shard(path: Path) -> list[Sample]:
    with np.load(path) as z:
        images, counts, types, uv = z["images"], z["counts"], z["types"], z["uv"]
    ends = np.cumsum(counts)
    starts = ends - counts
    return [Sample(images[i], types[a:b], uv[a:b]) for i, (a, b) in enumerate(zip(starts, ends, strict=True))]


__all__ = ["Sample", "read_shard", "write_shard"]
