"""The stage classifier: the frozen ResNet18-GN trunk on the global observer's 224 px view and an MLP
head over its features (`GLOBAL_TRUNK`: 512 x 2 x 2), trained with cross-entropy on the privileged stage
labels of recorded episodes, split by episode. Its penultimate layer (256-d) is the stage embedding a
learned kind may read, frozen (`StageModel.embed`)."""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from numpy.typing import NDArray
from torch import nn

from insertkit.calib.global_camera import GlobalView
from insertkit.lastmile.training.classify.heads import (
    FitConfig,
    Head,
    confusion,
    fit_head,
    load_model,
    predict_proba,
    save_model,
)
from insertkit.lastmile.training.classify.record import (
    ClassifierDataError,
    EpisodeSet,
    split_episodes,
)
from insertkit.lastmile.training.classify.trunks import GLOBAL_TRUNK, FrameFeatures
from insertkit.lastmile.training.stages import STAGES

KIND = "stages"
EMBEDDING_DIM = 256


@dataclass(frozen=True)
class StageFitConfig:
    validation_fraction: float = 0.25
    fit: FitConfig = FitConfig()


def stage_frames(
    data: EpisodeSet, episodes: NDArray[np.int64]
) -> tuple[NDArray[np.float32], NDArray[np.int64]]:
    """(global features flattened (N, 2048), privileged stage (N,)) of the episodes' global frames."""
    xs, ys = [], []
    for k in episodes:
        ep = data.episode(int(k))
        xs.append(ep["global_features"].reshape(len(ep["global_step"]), -1).astype(np.float32))
        ys.append(ep["priv_stage"][ep["global_step"]])
    return np.concatenate(xs), np.concatenate(ys).astype(np.int64)


def fit_stages(data: EpisodeSet, config: StageFitConfig = StageFitConfig()) -> tuple[Head, dict[str, Any]]:
    """The head fitted on the training episodes and its figures on the validation ones."""
    train, val = split_episodes(len(data), config.validation_fraction, config.fit.seed)
    x, y = stage_frames(data, train)
    head = fit_head(x, y, len(STAGES), config.fit)
    xv, yv = stage_frames(data, val)
    pred = predict_proba(head, xv).argmax(-1)
    m = confusion(yv, pred, len(STAGES))
    train_acc = float(np.mean(predict_proba(head, x).argmax(-1) == y))
    counts = np.bincount(yv, minlength=len(STAGES))
    metrics = {
        "train_episodes": train.tolist(),
        "validation_episodes": val.tolist(),
        "train_frames": len(y),
        "validation_frames": len(yv),
        "train_accuracy": train_acc,
        "validation_accuracy": float(np.trace(m) / max(1, m.sum())),
        # what always guessing the validation set's most common stage scores: the chance to beat
        "majority_accuracy": float(counts.max() / max(1, counts.sum())),
        "confusion": {"rows_true_columns_predicted": list(STAGES), "counts": m.tolist()},
    }
    return head, metrics


def save_stage_model(
    directory: str | os.PathLike[str],
    head: Head,
    data: EpisodeSet,
    metrics: dict[str, Any],
    config: StageFitConfig,
) -> Path:
    manifest = {
        "inputs": {
            "global_view": {
                "camera": "global",
                "image_size": GLOBAL_TRUNK.image_size,
                # > 1: a crop around the plug of a zoom x larger render (`global_view.render_global`)
                "zoom": int(data.manifest["config"].get("global_zoom", 1)),
                "lookahead_m": GlobalView().lookahead,
                "trunk": data.manifest["global_trunk"],
            }
        },
        "outputs": {"stages": list(STAGES), "embedding_dim": EMBEDDING_DIM},
        "data": {"path": str(data.root), "episodes": len(data)},
        "validation_fraction": config.validation_fraction,
        "metrics": metrics,
    }
    return save_model(directory, head, KIND, manifest, config.fit)


class StageEmbedder(nn.Module):
    """(B, g, g, 3) uint8 global views -> (B, 256) stage embeddings: the frozen trunk and the head's first
    layer as one module, so a deployed actor holds its stage model (`lastmile.deployed.DeployActorGlobal`)."""

    def __init__(self, features: FrameFeatures, head: Head) -> None:
        super().__init__()
        self.encoder, self.head = features.encoder, head

    def forward(self, views: torch.Tensor) -> torch.Tensor:
        f = self.encoder.features(views[:, None])  # one view: (B, 1, C, p, p)
        return self.head.embedding(f.reshape(f.shape[0], -1))


class StageModel:
    """A saved stage classifier with its trunk: the global view -> stage probabilities or the frozen
    256-d embedding. Reads the view alone (no privileged value)."""

    def __init__(self, path: str | os.PathLike[str], features: FrameFeatures | None = None) -> None:
        self.head, self.meta = load_model(path, KIND)
        self.features = features or FrameFeatures(GLOBAL_TRUNK, 1)
        want = self.meta["inputs"]["global_view"]["trunk"]["sha256"]
        if self.features.sha256() != want:
            raise ClassifierDataError(
                f"{path}: fitted on features of another trunk (sha256 {want[:12]}...); refit it with "
                "`insertkit classify stages` on a set recorded with this trunk"
            )
        for p in self.head.parameters():
            p.requires_grad_(False)  # stop-gradient: the policy never trains it
        v = self.meta["inputs"]["global_view"]
        # The view it reads: `render_global(cell, tcp_pose, model.view)` on a live cell.
        self.view = GlobalView(int(v["image_size"]), int(v.get("zoom", 1)), float(v.get("lookahead_m", 0.05)))

        self.embedder = StageEmbedder(self.features, self.head).eval()

    def _embedding(self, image: NDArray[np.uint8]) -> torch.Tensor:
        view = np.ascontiguousarray(image, np.uint8)
        g = self.view.size
        if view.shape != (g, g, 3):
            raise ClassifierDataError(f"the stage model reads a ({g}, {g}, 3) uint8 view, got {view.shape}")
        return self.embedder(torch.from_numpy(view)[None])

    @torch.no_grad()
    def embed(self, image: NDArray[np.uint8]) -> NDArray[np.float32]:
        """(256,) float32 stage embedding of one (224, 224, 3) uint8 global view."""
        return self._embedding(image)[0].numpy().astype(np.float32)

    @torch.no_grad()
    def stage(self, image: NDArray[np.uint8]) -> str:
        return STAGES[int(self.head.net[-1](self._embedding(image)).argmax(-1))]

    def sha256(self) -> str:
        """Of the head's weights and the trunk's: what a prior built with its embeddings is keyed by."""
        from insertkit.lastmile.training.prior import module_sha256

        return module_sha256(self.embedder)


__all__ = [
    "EMBEDDING_DIM",
    "StageEmbedder",
    "StageFitConfig",
    "StageModel",
    "fit_stages",
    "save_stage_model",
    "stage_frames",
]
