"""The deployed learned actor: a folder with `actor.pt` (TorchScript: inputs -> mean action in [-1, 1])
and `policy.json` (kind, residual scale, image size, action scale, descent profile, provenance). It
runs without insertkit's training code or the tracker package.

With the global observer (HIL-SERL's stage-aware third camera), the actor holds the frozen stage model
inside (`DeployActorGlobal`: trunk, head, stop-gradient) and reads the raw view (`global`); training
stores only the view's 256-d embedding (`stage`).
"""

from __future__ import annotations

import json
import os
import warnings
from collections.abc import Mapping
from dataclasses import asdict
from pathlib import Path
from typing import Any, cast

import torch
from torch import Tensor, nn

from insertkit.atomic import atomic_write, atomic_write_json
from insertkit.calib.global_camera import GlobalView
from insertkit.errors import InsertkitError
from insertkit.geometry_ctrl.standoff import DescentProfile
from insertkit.lastmile.observation import (
    GT_DIM,
    KINDS,
    STATE_DIM,
    BaseConfig,
    PolicyKind,
)

DEPLOY_FORMAT = "insertkit.lastmile-actor/1"
ACTOR_FILE = "actor.pt"
META_FILE = "policy.json"


class PolicyArtifactError(InsertkitError, FileNotFoundError):
    """A learned policy's deploy folder is missing, incomplete or of another kind."""


def kind_of(name: str) -> PolicyKind:
    if name not in KINDS:
        raise PolicyArtifactError(f"unknown learned policy kind {name!r}; use one of {sorted(KINDS)}")
    return KINDS[name]


# --- the deployed actor ------------------------------------------------------------------------------
class DeployActor(nn.Module):
    """encoder + action head, deterministic: (state, plug_type, images, gt) -> mean action in [-1, 1].
    Inputs a kind does not read are still passed (as zeros) so every artifact has one signature."""

    def __init__(self, encoder: nn.Module, head: nn.Module, head_kind: str) -> None:
        super().__init__()
        self.encoder, self.head, self.head_kind = encoder, head, head_kind

    def forward(self, state: Tensor, plug_type: Tensor, images: Tensor, gt: Tensor) -> Tensor:
        return self.act({"state": state, "plug_type": plug_type, "images": images, "gt": gt})

    def act(self, obs: dict[str, Tensor]) -> Tensor:
        z = self.encoder(obs)
        if self.head_kind == "sac":
            return cast(Any, self.head).deterministic(z)
        mean = self.head(z).chunk(2, dim=-1)[0]
        return mean.clamp(-1.0, 1.0)


class DeployActorGlobal(DeployActor):
    """A `DeployActor` that also reads the global view: `stage_embedder` (frozen) maps the (B, g, g, 3)
    uint8 view to the (B, STAGE_DIM) embedding the encoder's `stage` part was trained on."""

    def __init__(
        self, encoder: nn.Module, head: nn.Module, head_kind: str, stage_embedder: nn.Module
    ) -> None:
        super().__init__(encoder, head, head_kind)
        self.stage_embedder = stage_embedder

    def forward(  # type: ignore[override]
        self, state: Tensor, plug_type: Tensor, images: Tensor, gt: Tensor, global_view: Tensor
    ) -> Tensor:
        stage = self.stage_embedder(global_view)
        return self.act({"state": state, "plug_type": plug_type, "images": images, "gt": gt, "stage": stage})


class BCHead(nn.Module):
    """The BC policy's head alone, so the deployed module has the same encoder -> head shape as SAC."""

    def __init__(self, head: nn.Module) -> None:
        super().__init__()
        self.net = head

    def forward(self, z: Tensor) -> Tensor:
        return self.net(z)


def example_inputs(
    kind: PolicyKind, image_size: int, batch: int = 1, global_view: GlobalView | None = None
) -> tuple[Tensor, ...]:
    n = int(image_size) if kind.images else 1
    inputs = (
        torch.zeros(batch, STATE_DIM),
        torch.zeros(batch, dtype=torch.int64),
        torch.zeros(batch, 3, n, n, 3, dtype=torch.uint8),
        torch.zeros(batch, GT_DIM),
    )
    if global_view is None:
        return inputs
    g = int(global_view.size)
    return (*inputs, torch.zeros(batch, g, g, 3, dtype=torch.uint8))


def export_actor(
    directory: str | os.PathLike[str],
    encoder: nn.Module,
    head: nn.Module,
    head_kind: str,
    kind: PolicyKind,
    residual: bool,
    base: BaseConfig,
    image_size: int,
    action_scale: tuple[float, float],
    provenance: Mapping[str, Any] | None = None,
    stage_embedder: nn.Module | None = None,
    global_view: GlobalView | None = None,
) -> Path:
    """Trace the actor into `directory/actor.pt` (TorchScript) and write `policy.json`, atomically. With
    `stage_embedder` (the global view -> the `stage` input), the actor reads `global_view` too."""
    import copy

    if (stage_embedder is None) != (global_view is None):
        raise ValueError("export_actor: stage_embedder and global_view go together")
    root = Path(directory)
    root.mkdir(parents=True, exist_ok=True)
    parts = (copy.deepcopy(encoder).eval(), copy.deepcopy(head).eval(), head_kind)
    if stage_embedder is None:
        module: DeployActor = DeployActor(*parts).eval()
    else:
        module = DeployActorGlobal(*parts, copy.deepcopy(stage_embedder).eval()).eval()
    with torch.no_grad(), warnings.catch_warnings():
        # TorchScript is what the issue asks for and what runs without Python deps; torch 2.13 marks it
        # deprecated in favour of torch.export, whose artifacts need the same torch to load.
        warnings.simplefilter("ignore", DeprecationWarning)
        warnings.simplefilter("ignore", torch.jit.TracerWarning)
        example = example_inputs(kind, image_size, global_view=global_view)
        traced = torch.jit.trace(module, example, check_trace=False)
    buf = _bytes_of(traced)
    atomic_write(root / ACTOR_FILE, lambda f: f.write(buf))
    meta = {
        "format": DEPLOY_FORMAT,
        "kind": kind.name,
        "residual": bool(residual),
        "base": asdict(base),
        "image_size": int(image_size),
        "action_scale": list(action_scale),
        "state_dim": STATE_DIM,
        "provenance": dict(provenance or {}),
    }
    if global_view is not None:
        meta["global_view"] = asdict(global_view)
    atomic_write_json(root / META_FILE, meta)
    return root


def _bytes_of(script: torch.jit.ScriptModule) -> bytes:
    import io

    buf = io.BytesIO()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)
        torch.jit.save(script, buf)
    return buf.getvalue()


def read_meta(directory: str | os.PathLike[str]) -> dict[str, Any]:
    root = Path(directory)
    meta_p, actor_p = root / META_FILE, root / ACTOR_FILE
    if not meta_p.is_file() or not actor_p.is_file():
        raise PolicyArtifactError(
            f"{root}: no deployed actor ({META_FILE} and {ACTOR_FILE}); train one with `insertkit train "
            f"--policy NAME --logdir DIR` and pass --policy-path DIR/deploy"
        )
    meta = json.loads(meta_p.read_text())
    if meta.get("format") != DEPLOY_FORMAT:
        raise PolicyArtifactError(f"{meta_p}: format {meta.get('format')!r}, expected {DEPLOY_FORMAT!r}")
    return meta


def base_config_from(meta: Mapping[str, Any]) -> BaseConfig:
    b = dict(meta["base"])
    b["profile"] = DescentProfile(**b["profile"])
    return BaseConfig(**b)


__all__ = [
    "ACTOR_FILE",
    "DEPLOY_FORMAT",
    "META_FILE",
    "BCHead",
    "DeployActor",
    "DeployActorGlobal",
    "PolicyArtifactError",
    "base_config_from",
    "example_inputs",
    "export_actor",
    "kind_of",
    "read_meta",
]
