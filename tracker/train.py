"""Training of the keypoint network on shards of crops (``tracker/shards.py``; rendered by ``tracker/synth/dataset.py``).

Loss: CenterNet's penalty-reduced focal loss on per-type heatmaps (Gaussian targets, sigma 1 cell at stride
4) plus L1 on the sub-cell offsets in the 3x3 cells around each keypoint. Photometric augmentation per sample
(brightness, contrast, gamma, channel gains, Gaussian sensor noise, occasional blur). AdamW with warm-up and
cosine decay. Every ``checkpoint_every`` steps the full state (model, optimizer, step, RNG) is written
atomically to ``run/last.pt``; ``train(..., resume=True)`` continues from it. Validation on held-out shards
reports the pixel error of decoded keypoints (full-resolution crops and coarse crops apart).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import torch

from insertkit.atomic import atomic_write, atomic_write_json
from insertkit.tracker.engine import native_bf16
from insertkit.tracker.keypoints import catalog
from insertkit.tracker.nets import STRIDE, KeypointNet, decode, to_input
from insertkit.tracker.shards import Sample, read_shard


@dataclass(frozen=True)
class TrainConfig:
    steps: int = 2500
    batch: int = 12
    lr: float = 2e-3
    weight_decay: float = 1e-4
    warmup: int = 150
    offset_weight: float = 1.0
    heat_sigma: float = 1.0  # cells
    checkpoint_every: int = 100
    validate_every: int = 500
    val_shards: int = 2
    seed: int = 0
    # One intra-op thread: on a shared 2-core machine a second OpenMP thread stalls at every barrier
    # whenever another process holds the other core (steps went from 0.5 s to 5-10 s).
    threads: int = 1
    train_crop: int = 80  # random windows of the stored 128 px crops (cheaper steps, same scales)
    # bfloat16 autocast with channels-last tensors: ~2x faster on CPUs with AMX/AVX512-BF16, several times
    # slower where it is emulated (AVX2). None: on where the CPU has native bf16 (tracker/engine.py).
    bf16: bool | None = None


def build_targets(
    samples: list[Sample], n_types: int, size: int, sigma: float
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Heatmaps (B, T, h, w), offsets (B, T, 2, h, w) and the offset mask (B, T, h, w)."""
    h = w = size // STRIDE
    B = len(samples)
    heat = np.zeros((B, n_types, h, w), np.float32)
    off = np.zeros((B, n_types, 2, h, w), np.float32)
    mask = np.zeros((B, n_types, h, w), np.float32)
    best = np.full((B, n_types, h, w), np.inf, np.float32)
    ys, xs = np.mgrid[0:h, 0:w]
    for b, s in enumerate(samples):
        for t, (u, v) in zip(s.types.tolist(), s.uv.tolist(), strict=True):
            cx, cy = (u + 0.5) / STRIDE - 0.5, (v + 0.5) / STRIDE - 0.5  # continuous cell coordinates
            g = np.exp(-((xs - cx) ** 2 + (ys - cy) ** 2) / (2 * sigma**2))
            np.maximum(heat[b, t], g, out=heat[b, t])
            j0, i0 = round(cx), round(cy)
            for i in range(max(0, i0 - 1), min(h, i0 + 2)):
                for j in range(max(0, j0 - 1), min(w, j0 + 2)):
                    d = (j - cx) ** 2 + (i - cy) ** 2
                    if d < best[b, t, i, j]:
                        best[b, t, i, j] = d
                        off[b, t, 0, i, j] = cx - j
                        off[b, t, 1, i, j] = cy - i
                        mask[b, t, i, j] = 1.0
            if 0 <= i0 < h and 0 <= j0 < w:
                heat[b, t, i0, j0] = 1.0  # the peak cell; the offset carries the sub-cell position
    return torch.from_numpy(heat), torch.from_numpy(off), torch.from_numpy(mask)


def focal_loss(logits: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """CenterNet: -(1-p)^2 log p at peaks (target ~ 1), -(1-y)^4 p^2 log(1-p) elsewhere."""
    p = torch.sigmoid(logits).clamp(1e-4, 1 - 1e-4)
    pos = target > 0.99
    neg_w = (1 - target) ** 4
    pos_loss = -(((1 - p) ** 2) * torch.log(p))[pos].sum()
    neg_loss = -(neg_w * p**2 * torch.log(1 - p))[~pos].sum()
    n = pos.sum().clamp(min=1)
    return (pos_loss + neg_loss) / n


def augment(images: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    x = images.astype(np.float32) / 255.0
    B = len(x)
    x = x * rng.uniform(0.9, 1.1, (B, 1, 1, 3))  # channel gains
    mean = x.mean(axis=(1, 2, 3), keepdims=True)
    x = (x - mean) * rng.uniform(0.75, 1.3, (B, 1, 1, 1)) + mean  # contrast
    x = x * rng.uniform(0.7, 1.3, (B, 1, 1, 1))  # brightness
    x = np.clip(x, 0, 1) ** rng.uniform(0.8, 1.25, (B, 1, 1, 1))  # gamma
    blur = rng.random(B) < 0.2
    if blur.any():
        import cv2

        for b in np.flatnonzero(blur):
            x[b] = cv2.GaussianBlur(x[b], (0, 0), rng.uniform(0.4, 1.0))
    x = x + rng.normal(0, 1, x.shape).astype(np.float32) * rng.uniform(0, 5 / 255, (B, 1, 1, 1))
    return (np.clip(x, 0, 1) * 255).round().astype(np.uint8)


class ShardData:
    """All samples in memory (uint8), split by shard into training and validation."""

    def __init__(self, paths: list[Path], val_shards: int) -> None:
        paths = sorted(paths)
        if len(paths) <= val_shards:
            raise ValueError(f"need more than {val_shards} shards, found {len(paths)}")
        self.train = [s for p in paths[:-val_shards] for s in read_shard(p)]
        self.val = [s for p in paths[-val_shards:] for s in read_shard(p)]


def subcrop(samples: list[Sample], size: int, rng: np.random.Generator) -> list[Sample]:
    out = []
    for s in samples:
        h, w = s.image.shape[:2]
        if size >= min(h, w):
            out.append(s)
            continue
        x0, y0 = int(rng.integers(0, w - size + 1)), int(rng.integers(0, h - size + 1))
        uv = s.uv - np.array([x0, y0], np.float32)
        ok = np.all((uv >= -0.5) & (uv <= size - 0.5), axis=1)
        out.append(Sample(s.image[y0 : y0 + size, x0 : x0 + size], s.types[ok], uv[ok]))
    return out


def lr_at(step: int, cfg: TrainConfig) -> float:
    if step < cfg.warmup:
        return cfg.lr * (step + 1) / cfg.warmup
    t = (step - cfg.warmup) / max(1, cfg.steps - cfg.warmup)
    return cfg.lr * 0.5 * (1 + math.cos(math.pi * min(1.0, t)))


@torch.no_grad()
def evaluate(
    net: KeypointNet, samples: list[Sample], batch: int = 32, match_px: float = 3.0
) -> dict[str, float]:
    """Decoded keypoints against labels: error (crop px) of matched ones, recall and false positives."""
    net.eval()
    errs, n_label, n_det, n_match = [], 0, 0, 0
    for i in range(0, len(samples), batch):
        chunk = samples[i : i + batch]
        x = to_input(torch.from_numpy(np.stack([s.image for s in chunk])))
        heat, off = net(x)
        for s, dets in zip(chunk, decode(heat, off), strict=True):
            n_label += len(s.types)
            n_det += len(dets)
            for t, u, v, _ in dets:
                m = s.types == t
                if not m.any():
                    continue
                d = np.linalg.norm(s.uv[m] - np.array([u, v]), axis=1)
                if d.min() < match_px:
                    errs.append(float(d.min()))
                    n_match += 1
    net.train()
    e = np.array(errs) if errs else np.array([np.nan])
    return {
        "err_median_px": float(np.median(e)),
        "err_p90_px": float(np.percentile(e, 90)),
        "recall": n_match / max(1, n_label),
        "precision": n_match / max(1, n_det),
    }


def train(
    data_dir: Path,
    run_dir: Path,
    cfg: TrainConfig,
    resume: bool = True,
    progress: Callable[[int, dict], None] | None = None,
    max_minutes: float | None = None,
) -> Path:
    torch.set_num_threads(cfg.threads)
    bf16 = native_bf16() if cfg.bf16 is None else cfg.bf16
    run_dir.mkdir(parents=True, exist_ok=True)
    paths = sorted(data_dir.glob("shard_*.npz"))
    data = ShardData(paths, cfg.val_shards)
    n_types = len(catalog())
    # Module.to takes memory_format (torch's overloads omit it)
    net = KeypointNet(n_types).to(memory_format=torch.channels_last)  # type: ignore[call-overload]
    opt = torch.optim.AdamW(net.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    rng = np.random.default_rng(cfg.seed)
    torch.manual_seed(cfg.seed)
    step = 0
    last = run_dir / "last.pt"
    if resume and last.exists():
        blob = torch.load(last, map_location="cpu", weights_only=False)
        net.load_state_dict(blob["model"])
        opt.load_state_dict(blob["optim"])
        step = blob["step"]
        rng.bit_generator.state = blob["rng"]
        torch.set_rng_state(blob["torch_rng"])
    atomic_write_json(
        run_dir / "config.json", {"train": asdict(cfg), "n_train": len(data.train), "n_val": len(data.val)}
    )
    size = min(cfg.train_crop, data.train[0].image.shape[0])
    log = (run_dir / "log.jsonl").open("a")
    writer = None
    try:
        from torch.utils.tensorboard import SummaryWriter

        writer = SummaryWriter(str(run_dir / "tb"))
    except ImportError:
        pass
    t0 = time.time()

    def save() -> None:
        state = {
            "model": net.state_dict(),
            "optim": opt.state_dict(),
            "step": step,
            "rng": rng.bit_generator.state,
            "torch_rng": torch.get_rng_state(),
            "n_types": n_types,
            "catalog": [t.name for t in catalog()],
        }
        atomic_write(last, lambda f: torch.save(state, f))

    net.train()
    while step < cfg.steps:
        idx = rng.integers(len(data.train), size=cfg.batch)
        batch = subcrop([data.train[i] for i in idx], size, rng)
        images = augment(np.stack([s.image for s in batch]), rng)
        heat_t, off_t, mask = build_targets(batch, n_types, size, cfg.heat_sigma)
        for g in opt.param_groups:
            g["lr"] = lr_at(step, cfg)
        x = to_input(torch.from_numpy(images)).contiguous(memory_format=torch.channels_last)
        with torch.autocast("cpu", dtype=torch.bfloat16, enabled=bf16):
            heat, off = net(x)
        heat, off = heat.float(), off.float()
        l_heat = focal_loss(heat, heat_t)
        m = mask[:, :, None].expand_as(off)
        l_off = (torch.abs(off - off_t) * m).sum() / m.sum().clamp(min=1)
        loss = l_heat + cfg.offset_weight * l_off
        opt.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(net.parameters(), 5.0)
        opt.step()
        step += 1
        metrics = {"loss": loss.item(), "heat": l_heat.item(), "offset": l_off.item(), "lr": lr_at(step, cfg)}
        if writer is not None:
            for k, v in metrics.items():
                writer.add_scalar(f"train/{k}", v, step)
        if step % cfg.validate_every == 0 or step == cfg.steps:
            metrics.update({f"val_{k}": v for k, v in evaluate(net, data.val[:600]).items()})
            if writer is not None:
                for k, v in metrics.items():
                    if k.startswith("val_"):
                        writer.add_scalar(f"val/{k[4:]}", v, step)
        if step % cfg.checkpoint_every == 0 or step == cfg.steps:
            save()
        log.write(__import__("json").dumps({"step": step, **metrics, "wall_s": time.time() - t0}) + "\n")
        log.flush()
        if progress is not None:
            progress(step, metrics)
        if max_minutes is not None and time.time() - t0 > 60 * max_minutes:
            save()
            break
    log.close()
    if writer is not None:
        writer.close()
    return last


__all__ = ["TrainConfig", "augment", "build_targets", "evaluate", "focal_loss", "train"]
