"""The learned last-mile policies as plugins: a deployed actor folder (`insertkit episode --policy NAME
--policy-path DIR`) run as the staged pipeline's last mile, one class per kind (`residual_sac`, `rlpd`,
`gt_pose`, `bc_probe`; the entry points in pyproject name them here).

This is the learned kinds' public module: what they observe is `lastmile.observation` (the kinds, the
state vector, the axial base, `Featurizer`), the deployed artifact `lastmile.deployed` (TorchScript
export and `policy.json`); both are re-exported here, so `from insertkit.lastmile.learned import KINDS`
keeps working.

`gt_pose` is the ablation that reads the port pose: the truth, always (privileged by design:
`GTPosePolicy.privileged`). Whoever runs it hands the true port over (`set_port_truth`: the staged
pipeline does, and labels the run `privileged: port truth`); without it the policy refuses to act,
since the pipeline's own estimate compared with itself is a zero correction input. A policy that names
its global view (`LearnedLastMile.global_view`, from `policy.json`) gets it rendered by the executor.
"""

from __future__ import annotations

import os
import warnings
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
import torch
from numpy.typing import NDArray

from insertkit.board.config import Task
from insertkit.calib.global_camera import GlobalView
from insertkit.lastmile.deployed import (
    ACTOR_FILE,
    DEPLOY_FORMAT,
    META_FILE,
    BCHead,
    DeployActor,
    DeployActorGlobal,
    PolicyArtifactError,
    base_config_from,
    example_inputs,
    export_actor,
    kind_of,
    read_meta,
)
from insertkit.lastmile.interface import Handoff
from insertkit.lastmile.observation import (
    FT_SCALE,
    GT_DIM,
    GT_FINE_SCALE,
    GT_SCALE,
    KINDS,
    PORT_TRUTH,
    REL_POSE_SCALE,
    STAGE_DIM,
    STANDOFF_SCALE,
    STATE_DIM,
    TWIST_SCALE,
    AxialBase,
    BaseConfig,
    Featurizer,
    PolicyKind,
    PortTruthMissingError,
    gt_vector,
    state_vector,
)
from insertkit.transforms import Mat4


# --- the plugins --------------------------------------------------------------------------------------
class LearnedLastMile:
    """A deployed learned actor as a last-mile plugin. `path`: the deploy folder; without it,
    `$INSERTKIT_POLICY_PATH`, then `runs/train/<name>/deploy`."""

    name = "learned"
    kind_name: str | None = None  # the kind a subclass insists on

    def __init__(self, path: str | os.PathLike[str] | None = None) -> None:
        root = self._resolve(path)
        self.meta = meta = read_meta(root)
        if self.kind_name is not None and meta["kind"] != self.kind_name:
            raise PolicyArtifactError(
                f"{root} holds a {meta['kind']!r} actor; --policy {self.kind_name} needs a {self.kind_name!r} one"
            )
        state_dim = int(meta.get("state_dim", 19))  # exports before the field existed read 19
        if state_dim != STATE_DIM:
            raise PolicyArtifactError(
                f"{root}: the actor reads a {state_dim}-float state, this insertkit builds "
                f"{STATE_DIM} (the commanded target joined it on 2026-12-15); retrain it with `insertkit train`"
            )
        self.path = root
        self.kind = kind_of(meta["kind"])
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", DeprecationWarning)
            self.actor = torch.jit.load(str(root / ACTOR_FILE), map_location="cpu").eval()
        self.featurizer = Featurizer(self.kind, base_config_from(meta), residual=meta["residual"])
        self.image_size = int(meta["image_size"])
        # gt_pose reads the true port (privileged by design): the staged pipeline hands it over.
        self.privileged: tuple[str, ...] = (PORT_TRUTH,) if self.kind.gt_pose else ()
        # The global camera's view it reads (the executor renders it into every observation), or None.
        self.global_view = GlobalView(**meta["global_view"]) if meta.get("global_view") else None
        self._port_truth: Mat4 | None = None

    def _resolve(self, path: str | os.PathLike[str] | None) -> Path:
        if path is not None:
            return Path(path)
        env = os.environ.get("INSERTKIT_POLICY_PATH")
        if env:
            return Path(env)
        return Path("runs") / "train" / (self.kind_name or self.name) / "deploy"

    def reset(self, task: Task, handoff: Handoff) -> None:
        if tuple(handoff.action_scale) != tuple(self.meta["action_scale"]):
            raise PolicyArtifactError(
                f"{self.path}: trained with action scale {self.meta['action_scale']}, the handoff uses "
                f"{list(handoff.action_scale)}"
            )
        self.featurizer.reset(handoff)
        self._port_truth = None  # one episode's truth never reaches the next

    def set_port_truth(self, world_T_port: Mat4) -> None:
        """The true port pose of this episode, after `reset` (gt_pose reads it; the others ignore it)."""
        self._port_truth = np.asarray(world_T_port, float).copy()

    def act(self, obs: Mapping[str, Any]) -> NDArray[np.float64]:
        if self.kind.gt_pose and self._port_truth is None:
            raise PortTruthMissingError(
                f"{self.path}: gt_pose reads the true port pose (a privileged ablation); run it where the "
                "truth is handed over (insertkit episode --policy gt_pose, labelled privileged: port truth)"
            )
        x = self.featurizer.inputs(obs, world_T_port=self._port_truth)
        if self.global_view is not None:
            x["global"] = obs["global"]
        a = self.actor_action(x)
        action = self.featurizer.compose(a)
        self.featurizer.advance(action)
        return action

    @torch.no_grad()
    def actor_action(self, x: Mapping[str, Any]) -> NDArray[np.float64]:
        n = self.image_size if self.kind.images else 1
        images = torch.from_numpy(np.asarray(x["images"])[None]) if self.kind.images else None
        if images is None:
            images = torch.zeros(1, 3, n, n, 3, dtype=torch.uint8)
        elif images.shape[-2] != n:
            raise PolicyArtifactError(
                f"{self.path}: trained on {n} px images, the observation has {images.shape[-2]} px; "
                f"run the staged pipeline with image_size {n}"
            )
        gt = torch.from_numpy(x["gt"][None]) if self.kind.gt_pose else torch.zeros(1, GT_DIM)
        inputs = [torch.from_numpy(x["state"][None]), torch.tensor([int(x["plug_type"])]), images, gt]
        if self.global_view is not None:
            view = np.asarray(x["global"], np.uint8)
            g = self.global_view.size
            if view.shape != (g, g, 3):
                raise PolicyArtifactError(
                    f"{self.path}: reads a ({g}, {g}, 3) global view, the observation has {view.shape}"
                )
            inputs.append(torch.from_numpy(np.ascontiguousarray(view)[None]))
        return self.actor(*inputs)[0].numpy().astype(float)


class ResidualSACPolicy(LearnedLastMile):
    name = kind_name = "residual_sac"


class RLPDPolicy(LearnedLastMile):
    name = kind_name = "rlpd"


class GTPosePolicy(LearnedLastMile):
    name = kind_name = "gt_pose"
    privileged: tuple[str, ...] = (PORT_TRUTH,)  # the class says it too (labels from the registry)


class BCProbePolicy(LearnedLastMile):
    name = kind_name = "bc_probe"


__all__ = [
    "ACTOR_FILE",
    "DEPLOY_FORMAT",
    "FT_SCALE",
    "GT_DIM",
    "GT_FINE_SCALE",
    "GT_SCALE",
    "KINDS",
    "META_FILE",
    "PORT_TRUTH",
    "REL_POSE_SCALE",
    "STAGE_DIM",
    "STANDOFF_SCALE",
    "STATE_DIM",
    "TWIST_SCALE",
    "AxialBase",
    "BCHead",
    "BCProbePolicy",
    "BaseConfig",
    "DeployActor",
    "DeployActorGlobal",
    "Featurizer",
    "GTPosePolicy",
    "LearnedLastMile",
    "PolicyArtifactError",
    "PolicyKind",
    "PortTruthMissingError",
    "RLPDPolicy",
    "ResidualSACPolicy",
    "base_config_from",
    "example_inputs",
    "export_actor",
    "gt_vector",
    "kind_of",
    "read_meta",
    "state_vector",
]
