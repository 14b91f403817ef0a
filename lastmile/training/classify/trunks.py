"""The tracker's frozen ResNet18-GN trunk as the classifiers' feature extractor, and the preprocessing the
learned kinds already use (`lastmile.rl.nets.VisualEncoder.features`: ImageNet normalisation, one
forward per view), so a classifier and a policy see a frame the same way."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from numpy.typing import NDArray

from insertkit.lastmile.rl.nets import TrunkLevel, VisualEncoder, freeze


@dataclass(frozen=True)
class TrunkSpec:
    """Which level of the trunk, pooled to `pool` x `pool`, at which square image size."""

    level: int
    pool: int
    image_size: int


GLOBAL_TRUNK = TrunkSpec(level=3, pool=2, image_size=224)  # 512 x 2 x 2 of the 224 px side view
WRIST_TRUNK = TrunkSpec(level=2, pool=2, image_size=64)  # the rlpd kind's 256 x 2 x 2 per wrist view


class FrameFeatures:
    """uint8 views (B, V, H, W, 3) -> frozen trunk features (B, V, C, p, p) float32."""

    def __init__(self, spec: TrunkSpec, n_views: int, trunk: torch.nn.Module | None = None) -> None:
        from insertkit.tracker.learned import TRUNK_FILE, WEIGHTS_DIR
        from insertkit.tracker.nets import ResNet18GN, load_trunk

        self.spec = spec
        base = trunk if trunk is not None else load_trunk(WEIGHTS_DIR / TRUNK_FILE)
        self.trunk = freeze(TrunkLevel(base, spec.level, spec.pool))
        channels = ResNet18GN.channels[spec.level]
        # VisualEncoder's heads are unused here: it is the one place the views are normalised.
        self.encoder = VisualEncoder(self.trunk, channels, n_views=n_views).eval()
        self.shape = (n_views, channels, spec.pool, spec.pool)

    @torch.no_grad()
    def __call__(self, images: NDArray[np.uint8]) -> NDArray[np.float32]:
        x = torch.from_numpy(np.ascontiguousarray(images, np.uint8))
        if x.ndim != 5 or tuple(x.shape[2:4]) != (self.spec.image_size,) * 2:
            raise ValueError(
                f"expected (B, {self.shape[0]}, {self.spec.image_size}, {self.spec.image_size}, 3) images, "
                f"got {tuple(x.shape)}"
            )
        return self.encoder.features(x).numpy().astype(np.float32)

    def sha256(self) -> str:
        from insertkit.lastmile.training.prior import module_sha256

        return module_sha256(self.trunk)


__all__ = ["GLOBAL_TRUNK", "WRIST_TRUNK", "FrameFeatures", "TrunkSpec"]
