"""The learned last mile's observation pipeline: what each learned kind observes, and the axial base
motion a residual adds to.

Four kinds (the research's ladder), one pipeline:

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
the robot; the privileged state of the simulator never enters it (`tests/test_train.py` proves it).

`AxialBase` is the geometric finish as a pure delta: the standoff sequence of `GeometricDescent` along
the estimated plug axis, with no pull back to the estimated axis, so a residual's lateral corrections
accumulate instead of being undone. `Featurizer` turns one observation into the actor's inputs, the
same way in training, in the prior and deployed.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from insertkit.errors import InsertkitError
from insertkit.geometry_ctrl.actions import apply_delta, delta_action
from insertkit.geometry_ctrl.standoff import DescentProfile, descent_standoffs
from insertkit.lastmile.interface import Handoff
from insertkit.lastmile.rl.bc import pose7_to_T, relative_features
from insertkit.transforms import Mat4, inv, make_T, so3_exp, so3_log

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


__all__ = [
    "FT_SCALE",
    "GT_DIM",
    "GT_FINE_SCALE",
    "GT_SCALE",
    "KINDS",
    "PORT_TRUTH",
    "REL_POSE_SCALE",
    "STAGE_DIM",
    "STANDOFF_SCALE",
    "STATE_DIM",
    "TWIST_SCALE",
    "AxialBase",
    "BaseConfig",
    "Featurizer",
    "PolicyKind",
    "PortTruthMissingError",
    "gt_vector",
    "state_vector",
]
