"""Learned last-mile policies: what each one observes, the axial base motion a residual adds to, and the
deployed actor that `insertkit episode --policy NAME --policy-path DIR` runs.

Four kinds (the research's ladder), one observation pipeline:

| kind | inputs | action |
|---|---|---|
| `residual_sac` | tared F/T + proprioception (relative frame) + plug type | base descent + 0.3 x residual |
| `rlpd` | the same state + three wrist images through the tracker's frozen ResNet18-GN trunk | full delta |
| `gt_pose` | the same state + the port pose relative to the TCP (ground truth in training) | full delta |
| `bc_probe` | the same as `rlpd` (behaviour cloning instead of RL) | full delta |

The state vector (`STATE_DIM` floats, `state_vector`) is the relative frame of the seed's probe and
SERL's `RelativeFrame`: tared F/T, the TCP pose relative to the pose at the handoff (xyz, rotation
vector), the TCP twist in the TCP frame, the planned standoff of the base descent (a clock the
policy can read), and the commanded target relative to the handoff target (the robot's own command,
integrated from the executed actions: where a search pattern is, which the measured pose, lagging
the command through the compliance and the contact, does not say). Everything in it is available on
the robot; the privileged state of the simulator never enters it (`tests/test_train.py` proves it). `gt_pose` is the ablation that reads the port pose:
the truth, always (privileged by design: `GTPosePolicy.privileged`). Whoever runs it hands the true port
over (`set_port_truth`: the staged pipeline does, and labels the run `privileged: port truth`); without
it the policy refuses to act, since the pipeline's own estimate compared with itself is a zero
correction input.

`AxialBase` is the geometric finish as a pure delta: the standoff sequence of `GeometricDescent` along
the estimated plug axis, with no pull back to the estimated axis, so a residual's lateral corrections
accumulate instead of being undone.

A deployed actor is a folder: `actor.pt` (TorchScript: inputs -> mean action in [-1, 1]) and
`policy.json` (kind, residual scale, image size, action scale, descent profile, provenance). It runs
without insertkit's training code or the tracker package.

Every kind may also read the global observer (HIL-SERL's stage-aware third camera): a frozen stage model's
256-d embedding of the fixed global camera's view (`calib.global_camera.GlobalView`). Training stores the
embedding (`stage`); the deployed actor holds the stage model inside (`DeployActorGlobal`: trunk, head,
stop-gradient) and reads the raw view (`global`), which the executor renders because the policy names its
view (`LearnedLastMile.global_view`, from `policy.json`).

One idea in one file (about 500 lines): the learned kinds share one observation pipeline and one deployed
actor, and each kind is a few lines of it.
"""

from __future__ import annotations

import json
import os
import warnings
from collections.abc import Mapping
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, cast

import numpy as np
import torch
from numpy.typing import NDArray
from torch import Tensor, nn

from insertkit.atomic import atomic_write, atomic_write_json
from insertkit.board.config import Task
from insertkit.calib.global_camera import GlobalView
from insertkit.errors import InsertkitError
from insertkit.geometry_ctrl.actions import apply_delta, delta_action
from insertkit.geometry_ctrl.standoff import DescentProfile, descent_standoffs
from insertkit.lastmile.interface import Handoff
from insertkit.lastmile.rl.bc import pose7_to_T, relative_features
from insertkit.transforms import Mat4, inv, make_T, so3_exp, so3_log

DEPLOY_FORMAT = "insertkit.lastmile-actor/1"
ACTOR_FILE = "actor.pt"
META_FILE = "policy.json"
# Scales that bring each state entry to about unit size (SI units in, dimensionless out).
FT_SCALE = (20.0, 20.0, 20.0, 2.0, 2.0, 2.0)  # N, N m
REL_POSE_SCALE = (0.01, 0.01, 0.01, 0.05, 0.05, 0.05)  # m, rad
TWIST_SCALE = (0.05, 0.05, 0.05, 0.5, 0.5, 0.5)  # m/s, rad/s
STANDOFF_SCALE = 0.05  # m
GT_SCALE = (0.05, 0.05, 0.05, 1.0, 1.0, 1.0)  # m, rad
# The port relative to the pipeline's estimate is a sub-millimetre quantity: at GT_SCALE it would be
# ~0.006 and an MLP would not resolve it, yet it is the whole correction a residual has to make.
GT_FINE_SCALE = (0.001, 0.001, 0.001, 0.01, 0.01, 0.01)  # m, rad
STATE_DIM = 25
GT_DIM = 12
STAGE_DIM = 256  # the stage model's embedding (`lastmile.training.classify.stage.EMBEDDING_DIM`)


class PolicyArtifactError(InsertkitError, FileNotFoundError):
    """A learned policy's deploy folder is missing, incomplete or of another kind."""


class PortTruthMissingError(InsertkitError, RuntimeError):
    """`gt_pose` asked to act without the true port pose it reads (it is a privileged ablation)."""


PORT_TRUTH = "port truth"  # the label of `episodes.privileged` (lastmile cannot import episodes)


@dataclass(frozen=True)
class PolicyKind:
    name: str
    images: bool  # wrist images through the frozen trunk
    gt_pose: bool  # the port pose relative to the TCP
    residual: (
        bool  # action = base descent + residual_scale * actor output (the default; training may change it)
    )
    learner: str  # "sac" or "bc"


KINDS: dict[str, PolicyKind] = {
    "residual_sac": PolicyKind("residual_sac", images=False, gt_pose=False, residual=True, learner="sac"),
    "rlpd": PolicyKind("rlpd", images=True, gt_pose=False, residual=False, learner="sac"),
    "gt_pose": PolicyKind("gt_pose", images=False, gt_pose=True, residual=False, learner="sac"),
    "bc_probe": PolicyKind("bc_probe", images=True, gt_pose=False, residual=False, learner="bc"),
}


@dataclass(frozen=True)
class BaseConfig:
    """The axial base descent (GeometricDescent's profile) and how a residual is added to it."""

    press_depth: float = 0.003  # m past the seat
    profile: DescentProfile = DescentProfile(free_speed=0.03, insert_speed=0.012)
    residual_scale: float = 0.3  # env action units of a residual at |a| = 1 (0.6 mm / 6 mrad per step)
    # The commanded target stays in a box around the estimated axis through the handoff target (SERL's
    # absolute pose clip): an untrained or exploring actor cannot walk the plug off across the board.
    box_lateral: float = 0.004  # m off the axis
    box_back: float = 0.010  # m back from the handoff along the axis
    box_past_seat: float = 0.005  # m past the seat (plus the standoff and depth to it)
    box_rotation: float = 0.06  # rad from the handoff orientation


def kind_of(name: str) -> PolicyKind:
    if name not in KINDS:
        raise PolicyArtifactError(f"unknown learned policy kind {name!r}; use one of {sorted(KINDS)}")
    return KINDS[name]


# --- the observation pipeline ----------------------------------------------------------------------
class AxialBase:
    """The base descent of a residual policy: per step, a TCP-frame translation along the estimated plug
    axis by the next decrement of `descent_standoffs`, then nothing (the plan ends `press_depth` past the
    seat, which the compliant law turns into a gentle press)."""

    def __init__(self, handoff: Handoff, config: BaseConfig) -> None:
        final = -(handoff.entrance_depth + config.press_depth)
        plan = descent_standoffs(
            handoff.standoff, final, handoff.entrance_depth, handoff.policy_dt, config.profile
        )
        self.standoffs = np.array([handoff.standoff, *plan], dtype=float)
        self.axis = handoff.insertion_axis_tcp
        self.lin = float(handoff.action_scale[0])

    def planned_standoff(self, k: int) -> float:
        return float(self.standoffs[min(k, len(self.standoffs) - 1)])

    def action(self, k: int) -> NDArray[np.float64]:
        """The base action of step k (env units, TCP frame)."""
        if k + 1 >= len(self.standoffs):
            return np.zeros(6)
        step = self.standoffs[k] - self.standoffs[k + 1]
        return np.concatenate([self.axis * step / self.lin, np.zeros(3)])


def state_vector(
    obs: Mapping[str, Any],
    start_pose: NDArray[np.float32],
    planned_standoff: float,
    handoff_T_cmd: Mat4,
) -> NDArray[np.float32]:
    """(STATE_DIM,) float32: scaled tared F/T, start-relative pose, body twist, planned standoff and the
    commanded target in the handoff target's frame."""
    ft = np.asarray(obs["ft"], np.float64) / FT_SCALE
    rel = relative_features(start_pose, obs["tcp_pose"], obs["tcp_vel"])
    out = np.concatenate(
        [
            ft,
            rel[:6] / REL_POSE_SCALE,
            rel[6:] / TWIST_SCALE,
            [planned_standoff / STANDOFF_SCALE],
            _pose6(np.asarray(handoff_T_cmd, float)) / REL_POSE_SCALE,
        ]
    )
    return np.clip(out, -50.0, 50.0).astype(np.float32)


def _pose6(T: Mat4) -> NDArray[np.float64]:
    return np.concatenate([T[:3, 3], so3_log(T[:3, :3])])


def gt_vector(obs: Mapping[str, Any], world_T_port: Mat4, world_T_estimate: Mat4) -> NDArray[np.float32]:
    """(GT_DIM,) float32: the port pose in the TCP frame (xyz, rotation vector) at GT_SCALE, and the port
    pose in the frame of the pipeline's port estimate (the error of the handoff) at GT_FINE_SCALE."""
    port = np.asarray(world_T_port, float)
    coarse = _pose6(inv(pose7_to_T(obs["tcp_pose"])) @ port) / GT_SCALE
    fine = _pose6(inv(np.asarray(world_T_estimate, float)) @ port) / GT_FINE_SCALE
    return np.clip(np.concatenate([coarse, fine]), -50.0, 50.0).astype(np.float32)


class Featurizer:
    """Turns deploy observations into a learned policy's inputs and its actor output into an env action.
    One per episode: `reset` at the handoff, then per step `inputs(obs)`, `compose(a)` (or an action from
    elsewhere, `to_actor_action`), `advance(executed action)`. It integrates the commanded target the same
    way the executor does, to keep it in the box of `BaseConfig`."""

    def __init__(self, kind: PolicyKind, base: BaseConfig, residual: bool | None = None) -> None:
        self.kind, self.base_config = kind, base
        self.residual = kind.residual if residual is None else bool(residual)

    def reset(self, handoff: Handoff) -> None:
        self.handoff = handoff
        self.base = AxialBase(handoff, self.base_config)
        self.k = 0
        self.start_pose: NDArray[np.float32] | None = None
        self.world_T_cmd = np.asarray(handoff.world_T_tcp, float).copy()
        b = self.base_config
        self._deep = handoff.standoff + handoff.entrance_depth + b.box_past_seat

    def inputs(
        self, obs: Mapping[str, Any], world_T_port: Mat4 | None = None, features: Any = None
    ) -> dict[str, Any]:
        """The actor's inputs for one observation. `world_T_port` is read by gt_pose only, and required
        there (the truth; PortTruthMissingError without it); `features` (precomputed trunk features)
        replaces the images when given."""
        if self.start_pose is None:
            self.start_pose = np.asarray(obs["tcp_pose"], np.float32).copy()
        out: dict[str, Any] = {
            "state": state_vector(
                obs,
                self.start_pose,
                self.base.planned_standoff(self.k),
                inv(np.asarray(self.handoff.world_T_tcp, float)) @ self.world_T_cmd,
            ),
            "plug_type": np.int64(obs["plug_type"]),
        }
        if self.kind.images:
            if features is not None:
                out["features"] = features
            else:
                out["images"] = np.asarray(obs["images"], np.uint8)
        if self.kind.gt_pose:
            if world_T_port is None:  # the estimate in its place would make the correction input zero
                raise PortTruthMissingError(
                    "gt_pose reads the true port pose (a privileged ablation): pass world_T_port (the "
                    "staged pipeline hands it over with set_port_truth and labels the run privileged)"
                )
            out["gt"] = gt_vector(obs, world_T_port, self.handoff.world_T_port)
        return out

    def base_action(self) -> NDArray[np.float64]:
        return self.base.action(self.k) if self.residual else np.zeros(6)

    def compose(self, actor_action: Any) -> NDArray[np.float64]:
        """The env action: base + residual_scale * a (residual), or a itself; clipped to [-1, 1] and so
        that the commanded target stays in the box."""
        a = np.asarray(actor_action, float).reshape(6)
        if self.residual:
            a = self.base_action() + self.base_config.residual_scale * a
        a = np.clip(a, -1.0, 1.0)
        scale = self.handoff.action_scale
        proposed = apply_delta(self.world_T_cmd, a, scale)
        boxed = self.clip_to_box(proposed)
        if boxed is proposed:
            return a
        return delta_action(self.world_T_cmd, boxed, scale)[0]

    def clip_to_box(self, world_T_target: Mat4) -> Mat4:
        """The target itself if inside the box around the handoff axis, else the nearest pose on it."""
        b, H = self.base_config, np.asarray(self.handoff.world_T_tcp, float)
        D = inv(H) @ world_T_target
        p, axis = D[:3, 3], self.base.axis
        axial = float(p @ axis)
        lateral = p - axial * axis
        rot = so3_log(D[:3, :3])
        r_lat, r_rot = float(np.linalg.norm(lateral)), float(np.linalg.norm(rot))
        inside = r_lat <= b.box_lateral and -b.box_back <= axial <= self._deep and r_rot <= b.box_rotation
        if inside:
            return world_T_target
        if r_lat > b.box_lateral:
            lateral = lateral * (b.box_lateral / r_lat)
        if r_rot > b.box_rotation:
            rot = rot * (b.box_rotation / r_rot)
        p = lateral + float(np.clip(axial, -b.box_back, self._deep)) * axis
        return H @ make_T(so3_exp(rot), p)

    def to_actor_action(self, env_action: Any) -> NDArray[np.float32]:
        """The actor output that would have produced `env_action` (demonstrations, interventions)."""
        a = np.asarray(env_action, float).reshape(6)
        if self.residual:
            a = (a - self.base_action()) / self.base_config.residual_scale
        return np.clip(a, -1.0, 1.0).astype(np.float32)

    def advance(self, executed_action: Any) -> None:
        """Step k done: the commanded target moved by the action the cell executed."""
        self.world_T_cmd = apply_delta(self.world_T_cmd, executed_action, self.handoff.action_scale)
        self.k += 1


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
    "KINDS",
    "STAGE_DIM",
    "STATE_DIM",
    "AxialBase",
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
    "export_actor",
    "gt_vector",
    "read_meta",
    "state_vector",
]
