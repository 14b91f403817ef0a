"""The keypoint network: a ResNet18 trunk with GroupNorm (written here; no pretrained weights) and a
CenterNet-style head (per-type heatmaps plus sub-cell offsets at stride 4).

* :class:`ResNet18GN` is the perception trunk. Its weights are saved on their own
  (``save_trunk``/``load_trunk``) because the multimodal RLPD policy reuses it frozen; it returns the
  four stage outputs (strides 4, 8, 16, 32; 64, 128, 256, 512 channels).
* :class:`KeypointNet` adds a light top-down neck (FPN-style, 64 channels) to stride 4 and a head with one
  heatmap logit and two offsets (x, y, in cells) per keypoint type.
* :func:`decode` turns the head's maps into keypoints: local maxima of the sigmoid heatmap above a
  threshold, each moved by its offset, in input-image pixels (OpenCV convention, pixel centres at integers).

Input images are RGB uint8 converted by :func:`to_input` (mean 0.5, scale 0.25 per channel).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, cast

import torch
import torch.nn.functional as F  # noqa: N812
from torch import nn

STRIDE = 4


def group_norm(channels: int) -> nn.GroupNorm:
    return nn.GroupNorm(min(32, max(1, channels // 16)), channels)


class BasicBlock(nn.Module):
    def __init__(self, cin: int, cout: int, stride: int) -> None:
        super().__init__()
        self.conv1 = nn.Conv2d(cin, cout, 3, stride, 1, bias=False)
        self.gn1 = group_norm(cout)
        self.conv2 = nn.Conv2d(cout, cout, 3, 1, 1, bias=False)
        self.gn2 = group_norm(cout)
        self.down = (
            None
            if cin == cout and stride == 1
            else nn.Sequential(nn.Conv2d(cin, cout, 1, stride, bias=False), group_norm(cout))
        )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        y = F.relu(self.gn1(self.conv1(x)))
        y = self.gn2(self.conv2(y))
        return F.relu(y + (x if self.down is None else self.down(x)))


class ResNet18GN(nn.Module):
    """ResNet18 (2-2-2-2 basic blocks) with GroupNorm in place of BatchNorm: batch-size independent, so
    it trains with small CPU batches and runs frozen inside an RL learner."""

    channels = (64, 128, 256, 512)

    def __init__(self) -> None:
        super().__init__()
        self.stem = nn.Sequential(
            nn.Conv2d(3, 64, 7, 2, 3, bias=False),
            group_norm(64),
            nn.ReLU(inplace=True),
            nn.MaxPool2d(3, 2, 1),
        )
        layers = []
        cin = 64
        for i, c in enumerate(self.channels):
            layers.append(nn.Sequential(BasicBlock(cin, c, 1 if i == 0 else 2), BasicBlock(c, c, 1)))
            cin = c
        self.layer1, self.layer2, self.layer3, self.layer4 = layers
        for m in self.modules():
            if isinstance(m, nn.Conv2d):
                nn.init.kaiming_normal_(m.weight, mode="fan_out", nonlinearity="relu")
        for m in self.modules():  # zero-init the last norm of each residual branch (Goyal et al.)
            if isinstance(m, BasicBlock):
                nn.init.zeros_(m.gn2.weight)

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, ...]:
        x = self.stem(x)
        c1 = self.layer1(x)
        c2 = self.layer2(c1)
        c3 = self.layer3(c2)
        c4 = self.layer4(c3)
        return c1, c2, c3, c4


class KeypointNet(nn.Module):
    # Set by `tracker.learned.load_net` (the weights it read).
    weights_path: Path
    weights_sha256: str

    def __init__(self, n_types: int, neck: int = 64) -> None:
        super().__init__()
        self.n_types = n_types
        self.trunk = ResNet18GN()
        self.lateral = nn.ModuleList(nn.Conv2d(c, neck, 1) for c in ResNet18GN.channels)
        self.smooth = nn.Sequential(
            nn.Conv2d(neck, neck, 3, 1, 1, bias=False), group_norm(neck), nn.ReLU(inplace=True)
        )
        self.head = nn.Sequential(
            nn.Conv2d(neck, neck, 3, 1, 1), nn.ReLU(inplace=True), nn.Conv2d(neck, 3 * n_types, 1)
        )
        nn.init.constant_(cast(Any, self.head[-1]).bias[:n_types], -4.6)  # heatmaps start near p = 0.01

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        return self.split(self.forward_raw(x))

    def forward_raw(self, x: torch.Tensor) -> torch.Tensor:
        """The head's map, (B, 3 * n_types, H / 4, W / 4): heatmap logits, then x and y offsets per type
        (FX-traceable, for the int8 graph of ``tracker/engine.py``)."""
        feats = self.trunk(x)
        y = self.lateral[3](feats[3])
        for i in (2, 1, 0):
            lat = self.lateral[i](feats[i])
            y = lat + F.interpolate(
                y, size=(lat.shape[2], lat.shape[3]), mode="bilinear", align_corners=False
            )
        return self.head(self.smooth(y))

    def split(self, out: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``forward_raw``'s map as (heat (B, n, h, w), offset (B, n, 2, h, w))."""
        n = self.n_types
        b, _, h, w = out.shape
        return out[:, :n], out[:, n:].reshape(b, n, 2, h, w)


def to_input(images: torch.Tensor) -> torch.Tensor:
    """uint8 (B, H, W, 3) -> float (B, 3, H, W), centred and scaled."""
    return (images.permute(0, 3, 1, 2).float() / 255.0 - 0.5) / 0.25


REFINE = ("peak", "vote3")
# row and column steps to the 3 x 3 neighbourhood of a cell, row-major
_ROW_STEPS = torch.tensor([-1, -1, -1, 0, 0, 0, 1, 1, 1])
_COL_STEPS = torch.tensor([-1, 0, 1, -1, 0, 1, -1, 0, 1])


@torch.no_grad()
def decode(
    heat: torch.Tensor,
    offset: torch.Tensor,
    threshold: float = 0.3,
    max_per_type: int = 8,
    refine: str = "peak",
) -> list[list[tuple[int, float, float, float]]]:
    """Per image, ``(type, u, v, score)`` for every local maximum of the heatmap above ``threshold``.

    ``u, v`` are input-image pixels. ``refine="peak"``: the peak cell's centre plus its offset, times the
    stride. ``refine="vote3"``: every cell of the peak's 3 x 3 neighbourhood votes for its own centre plus
    its own offset, weighted by its heatmap probability (cells outside the map weigh 0); the average is the
    keypoint (on fresh standoff renders it lowers the fine pass's per-axis RMS error by ~7% before, and
    ~20% after, the per-type bias correction: ``benchmarks/tracker.py --pixel-errors``).
    """
    if refine not in REFINE:
        raise ValueError(f"refine {refine!r}; use one of {REFINE}")
    prob = torch.sigmoid(heat)
    keep = (prob == F.max_pool2d(prob, 3, 1, 1)) & (prob > threshold)
    b_all, t_all, i_all, j_all = torch.nonzero(keep, as_tuple=True)
    s_all = prob[b_all, t_all, i_all, j_all]
    if refine == "vote3" and len(b_all):
        # the 3 x 3 neighbourhood of each peak only, gathered in place (cells outside the map do not vote;
        # padding the whole maps to the same end cost a third of the decode)
        h, w = prob.shape[-2:]
        ii, jj = i_all[:, None] + _ROW_STEPS, j_all[:, None] + _COL_STEPS  # (K, 9)
        inside = (ii >= 0) & (ii < h) & (jj >= 0) & (jj < w)
        ic, jc = ii.clamp(0, h - 1), jj.clamp(0, w - 1)
        bb, tt = b_all[:, None], t_all[:, None]
        p = torch.where(inside, prob[bb, tt, ic, jc], 0.0).double()
        ou, ov = offset[bb, tt, 0, ic, jc].double(), offset[bb, tt, 1, ic, jc].double()
        u_all = ((p * ((jj + 0.5 + ou) * STRIDE - 0.5)).sum(1) / p.sum(1)).tolist()
        v_all = ((p * ((ii + 0.5 + ov) * STRIDE - 0.5)).sum(1) / p.sum(1)).tolist()
    else:
        ox_all = offset[b_all, t_all, 0, i_all, j_all].double()
        oy_all = offset[b_all, t_all, 1, i_all, j_all].double()
        u_all = ((j_all.double() + 0.5 + ox_all) * STRIDE - 0.5).tolist()
        v_all = ((i_all.double() + 0.5 + oy_all) * STRIDE - 0.5).tolist()
    b_l, t_l, s_l = b_all.tolist(), t_all.tolist(), s_all.tolist()
    per_image: list[list[int]] = [[] for _ in range(prob.shape[0])]
    for k, b in enumerate(b_l):
        per_image[b].append(k)
    out: list[list[tuple[int, float, float, float]]] = []
    for rows in per_image:
        rows.sort(key=lambda k: -s_l[k])  # stable: ties keep the (type, row, column) order
        counts: dict[int, int] = {}
        dets = []
        for k in rows:
            tt = t_l[k]
            if counts.get(tt, 0) >= max_per_type:
                continue
            counts[tt] = counts.get(tt, 0) + 1
            dets.append((tt, u_all[k], v_all[k], s_l[k]))
        out.append(dets)
    return out


def save_trunk(net: KeypointNet | ResNet18GN, path: str | Path) -> None:
    """The trunk alone (``ResNet18GN`` weights, int8 per channel: ~11 MB), for reuse frozen."""
    from insertkit.atomic import atomic_write

    trunk = net.trunk if isinstance(net, KeypointNet) else net
    blob = {"arch": "ResNet18GN", "format": "int8-per-channel", "state": quantize_state(trunk.state_dict())}
    atomic_write(path, lambda f: torch.save(blob, f))


def load_trunk(path: str | Path) -> ResNet18GN:
    """A ``ResNet18GN`` with the saved weights (``requires_grad`` left on; freeze it as you need)."""
    blob = torch.load(path, map_location="cpu", weights_only=True)
    if blob.get("arch") != "ResNet18GN":
        raise ValueError(f"{path}: not a ResNet18GN trunk file (arch {blob.get('arch')!r})")
    trunk = ResNet18GN()
    trunk.load_state_dict(dequantize_state(blob["state"]))
    return trunk


def quantize_state(state: dict[str, torch.Tensor]) -> dict[str, dict]:
    """Conv/linear weights as int8 per output channel (symmetric) with float16 scales; the rest float16.

    A ResNet18 is 11 M parameters: 45 MB in float32, 22 MB in float16, ~11 MB this way.
    """
    out: dict[str, dict] = {}
    for k, v in state.items():
        v = v.detach().float()
        if v.ndim >= 2:
            flat = v.reshape(v.shape[0], -1)
            scale = flat.abs().amax(1).clamp(min=1e-12) / 127.0
            q = torch.round(flat / scale[:, None]).clamp(-127, 127).to(torch.int8)
            out[k] = {"q": q.reshape(v.shape), "scale": scale.half()}
        else:
            out[k] = {"f": v.half()}
    return out


def dequantize_state(blob: dict[str, dict]) -> dict[str, torch.Tensor]:
    out = {}
    for k, v in blob.items():
        if "q" in v:
            q = v["q"].float()
            out[k] = (q.reshape(q.shape[0], -1) * v["scale"].float()[:, None]).reshape(q.shape)
        else:
            out[k] = v["f"].float()
    return out


__all__ = [
    "REFINE",
    "STRIDE",
    "KeypointNet",
    "ResNet18GN",
    "decode",
    "dequantize_state",
    "load_trunk",
    "quantize_state",
    "save_trunk",
    "to_input",
]
