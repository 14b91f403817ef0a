"""The classifiers' shared parts: an MLP head over standardised inputs whose penultimate layer is the
embedding, its seeded fit (cross-entropy, class-balanced), the figures (confusion matrix, precision and
recall) and the model folder (`head.pt` + `manifest.json`: inputs, trunk, metrics, provenance)."""

from __future__ import annotations

import json
import os
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from numpy.typing import NDArray
from torch import nn

from insertkit.atomic import atomic_write, atomic_write_json
from insertkit.errors import InsertkitError
from insertkit.lastmile.rl.nets import mlp, seeded

MODEL_FORMAT = "insertkit.classifier/1"
HEAD_FILE = "head.pt"
MODEL_MANIFEST = "manifest.json"


class ClassifierModelError(InsertkitError, FileNotFoundError):
    """A classifier folder that is missing, incomplete or of another kind (names the fix)."""


@dataclass(frozen=True)
class FitConfig:
    hidden: int = 256  # the embedding's width (the seed's 256, the size of the visual latent)
    epochs: int = 60
    batch_size: int = 256
    lr: float = 1e-3
    weight_decay: float = 1e-4
    seed: int = 0


class Head(nn.Module):
    """Standardise -> Linear(in, hidden) -> ReLU [the embedding] -> Linear(hidden, classes)."""

    mean: torch.Tensor  # buffers (register_buffer)
    std: torch.Tensor

    def __init__(self, in_dim: int, classes: int, hidden: int, seed: int) -> None:
        super().__init__()
        with seeded(seed):
            self.net = mlp(in_dim, (hidden,), classes)
        self.register_buffer("mean", torch.zeros(in_dim))
        self.register_buffer("std", torch.ones(in_dim))
        self.in_dim, self.classes, self.hidden = int(in_dim), int(classes), int(hidden)

    def embedding(self, x: torch.Tensor) -> torch.Tensor:
        return self.net[:-1]((x - self.mean) / self.std)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.net[-1](self.embedding(x))


def fit_head(
    x: NDArray[np.float32], y: NDArray[np.int64], classes: int, config: FitConfig = FitConfig()
) -> Head:
    """A head trained on (x, y) with Adam, classes weighted by inverse frequency (a rare stage or the
    seated frames count as much as the common ones); the same inputs and seed give the same head."""
    x_t, y_t = torch.as_tensor(x, dtype=torch.float32), torch.as_tensor(y, dtype=torch.int64)
    if len(x_t) == 0 or x_t.ndim != 2:
        raise ClassifierModelError(f"fit_head needs (N, D) inputs with N > 0, got {tuple(x_t.shape)}")
    head = Head(x_t.shape[1], classes, config.hidden, config.seed)
    head.mean.copy_(x_t.mean(0))
    head.std.copy_(x_t.std(0).clamp_min(1e-3))
    counts = torch.bincount(y_t, minlength=classes).to(torch.float32)
    weight = torch.where(counts > 0, counts.sum() / (classes * counts.clamp_min(1)), torch.zeros(()))
    loss_fn = nn.CrossEntropyLoss(weight=weight)
    opt = torch.optim.AdamW(head.parameters(), lr=config.lr, weight_decay=config.weight_decay)
    gen = torch.Generator().manual_seed(config.seed)
    head.train()
    for _ in range(config.epochs):
        order = torch.randperm(len(x_t), generator=gen)
        for i in range(0, len(order), config.batch_size):
            b = order[i : i + config.batch_size]
            opt.zero_grad()
            loss_fn(head(x_t[b]), y_t[b]).backward()
            opt.step()
    return head.eval()


@torch.no_grad()
def predict_proba(head: Head, x: NDArray[np.float32]) -> NDArray[np.float64]:
    return torch.softmax(head(torch.as_tensor(x, dtype=torch.float32)), -1).numpy().astype(float)


def confusion(y_true: NDArray[np.int64], y_pred: NDArray[np.int64], classes: int) -> NDArray[np.int64]:
    """Counts, rows: the true class, columns: the predicted one."""
    m = np.zeros((classes, classes), np.int64)
    np.add.at(m, (np.asarray(y_true, int), np.asarray(y_pred, int)), 1)
    return m


def precision_recall(y_true: NDArray[np.bool_], y_pred: NDArray[np.bool_]) -> dict[str, float | int]:
    t, p = np.asarray(y_true, bool), np.asarray(y_pred, bool)
    tp, fp, fn = int(np.sum(t & p)), int(np.sum(~t & p)), int(np.sum(t & ~p))
    return {
        "tp": tp,
        "fp": fp,
        "fn": fn,
        "tn": int(np.sum(~t & ~p)),
        "precision": tp / (tp + fp) if tp + fp else float("nan"),
        "recall": tp / (tp + fn) if tp + fn else float("nan"),
    }


def save_model(
    directory: str | os.PathLike[str], head: Head, kind: str, manifest: dict[str, Any], fit: FitConfig
) -> Path:
    """`head.pt` (the state dict) and `manifest.json` (what it reads, how it was fitted, its figures)."""
    import io

    root = Path(directory)
    root.mkdir(parents=True, exist_ok=True)
    buf = io.BytesIO()
    torch.save(head.state_dict(), buf)
    atomic_write(root / HEAD_FILE, lambda f: f.write(buf.getvalue()))
    meta = {
        "format": MODEL_FORMAT,
        "kind": kind,
        "head": {"in_dim": head.in_dim, "classes": head.classes, "hidden": head.hidden},
        "fit": asdict(fit),
        **manifest,
    }
    atomic_write_json(root / MODEL_MANIFEST, json.loads(json.dumps(meta, default=_jsonable)))
    return root


def _jsonable(o: Any) -> Any:
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, np.generic):
        return o.item()
    raise TypeError(type(o).__name__)


def load_model(directory: str | os.PathLike[str], kind: str) -> tuple[Head, dict[str, Any]]:
    root = Path(directory)
    meta_p, head_p = root / MODEL_MANIFEST, root / HEAD_FILE
    if not meta_p.is_file() or not head_p.is_file():
        raise ClassifierModelError(
            f"{root}: no classifier ({MODEL_MANIFEST} and {HEAD_FILE}); fit one with "
            f"`insertkit classify {kind} --data DIR --out {root}`"
        )
    meta = json.loads(meta_p.read_text())
    if meta.get("format") != MODEL_FORMAT or meta.get("kind") != kind:
        raise ClassifierModelError(
            f"{meta_p}: a {meta.get('kind')!r} classifier of format {meta.get('format')!r}; this needs a "
            f"{kind!r} one of format {MODEL_FORMAT!r} (`insertkit classify {kind}`)"
        )
    h = meta["head"]
    head = Head(int(h["in_dim"]), int(h["classes"]), int(h["hidden"]), 0)
    head.load_state_dict(torch.load(head_p, map_location="cpu", weights_only=True))
    return head.eval(), meta


__all__ = [
    "ClassifierModelError",
    "FitConfig",
    "Head",
    "confusion",
    "fit_head",
    "load_model",
    "precision_recall",
    "predict_proba",
    "save_model",
]
