"""Gymnasium environment for the last-mile phase: from a mouth-relative handoff to the insertion event.

Each reset draws a trial (or takes `options["trial"]`), builds a fresh `Workcell`, and places the arm at
the handoff directly (IK, no approach motion): the true plug tip on the port axis `handoff` metres before
the mouth, plus a small lateral error in the port frame. The policy then sends bounded 6-DoF Cartesian
deltas of the TCP target, expressed in the TCP frame and accumulated on the commanded target, which the
cell executes compliantly over `policy_dt`.

The observation holds what a deployed policy has: three wrist images, the tared F/T wrench, the measured
TCP pose and twist, and the plug type, exactly as the policy API (`insertkit.api.OBSERVATION_FIELDS`,
`state_observation`) defines them, read through `robot_view(cell)` (any ground truth on that path
raises). Everything privileged (tip pose in the port frame, lateral error, depth, insertion result,
off-limit contacts) goes to `info` and into the reward only.

Reward: potential-based shaping `Phi(s') - Phi(s) - c` with the funnel potential of `funnel_potential`,
plus a terminal bonus on the insertion event (+75 in the target port, -12 in another port).

One idea in one file (about 430 lines): the Gymnasium environment of the last mile; its reset options and
reward live with the step they shape.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any, cast

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from numpy.typing import ArrayLike, NDArray

# The observation spec, its bounds and the action defaults are the policy API's (one definition).
from insertkit.api import (
    CAMERAS,
    DEFAULT_ACTION_SCALE,
    DEFAULT_GAINS,
    GLOBAL_OBSERVATION,
    IMAGE_SIZE,
    OBSERVATION_FIELDS,
    ImpedanceGains,
    ObservationField,
    RobotIO,
    state_observation,
)
from insertkit.board.config import PLUG_TYPES, Trial, random_trial
from insertkit.calib.global_camera import GlobalView, render_global
from insertkit.geometry_ctrl.standoff import standoff_tcp_target
from insertkit.robot_io import robot_view
from insertkit.sim.trace import insertion_of
from insertkit.sim.workcell import SimulationUnstableError, Workcell
from insertkit.sim.world import WORLD_T_ROBOT_BASE, WorldOptions
from insertkit.transforms import Mat4, inv, make_T, so3_exp

ENV_ID = "insertkit/LastMile-v0"
HANDOFF_ATTEMPTS = 20  # trials redrawn when the handoff pose is out of reach
RESET_OPTIONS = ("trial", "inject_ft_nan", "start")


@dataclass(frozen=True)
class StartOffset:
    """A start off the nominal handoff (reset option "start"; the training harness's failure scenarios,
    `lastmile.training.scenarios`). `lateral` (m, port x y) replaces the drawn handoff error; `standoff`
    (m) the config's; after the tare the command is driven `press` (m) past the mouth plane along the port
    axis (hard contact on the face when off the axis); `grasp_offset` (tip_T_tip': the plug misoriented
    in the grasp) is applied to the true grasp, and the arm is placed by the grasp without it."""

    lateral: tuple[float, float] | None = None
    standoff: float | None = None
    press: float = 0.0
    grasp_offset: Mat4 | None = None


class HandoffUnreachableError(ValueError):
    """The handoff TCP pose of a trial has no IK solution within the joint limits."""


# --- reward ---------------------------------------------------------------------------------------
@dataclass(frozen=True)
class FunnelParams:
    """Shape of the funnel potential (SI units; potential values are reward units)."""

    lateral_weight: float = 10.0  # potential lost far off the axis
    lateral_scale: float = 0.005  # m: tanh scale of the lateral term (slope 2 per mm near the axis)
    axial_weight: float = 20.0  # potential gained on the axis from `axial_range` above the mouth to seated
    axial_range: float = 0.06  # m before the mouth where axial progress starts to count
    mouth_radius: float = 0.0015  # m: funnel radius at and past the mouth
    free_radius: float = 0.010  # m: funnel radius `funnel_height` before the mouth and further out
    funnel_height: float = 0.020  # m over which the funnel narrows from free_radius to mouth_radius

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            if not np.isfinite(v) or v <= 0:
                raise ValueError(f"FunnelParams.{f.name} must be a finite positive number, got {v!r}")


def funnel_potential(tip_in_port: Mat4, entrance_depth: float, params: FunnelParams | None = None) -> float:
    """Phi of the plug tip pose in the port frame (privileged): always-on lateral alignment plus axial
    progress gated by a smooth funnel of the lateral error.

    With r the lateral distance of the tip from the port axis and d its depth past the mouth
    (d = z + entrance_depth; d < 0 before the mouth), Phi = -w_lat tanh(r / s_lat) + w_ax g(r, d) p(d),
    p(d) = clip((d + axial_range) / (axial_range + entrance_depth), 0, 1) and
    g(r, d) = exp(-(r / R(d))^2), where R(d) narrows smoothly from free_radius (d <= -funnel_height) to
    mouth_radius (d >= 0). On the axis g = 1, so descending always pays. Off the axis, descending into
    the funnel's throat lowers Phi (g shrinks faster than p grows), and once g -> 0 pushing on past the
    mouth pays (almost) nothing.
    """
    p = params or FunnelParams()
    T = np.asarray(tip_in_port, dtype=float)
    r = float(np.hypot(T[0, 3], T[1, 3]))
    d = float(T[2, 3]) + float(entrance_depth)
    lateral = -p.lateral_weight * np.tanh(r / p.lateral_scale)
    s = float(np.clip(-d / p.funnel_height, 0.0, 1.0))
    s = s * s * (3.0 - 2.0 * s)  # smoothstep: C1 where the funnel meets its rim and its throat
    radius = p.mouth_radius + (p.free_radius - p.mouth_radius) * s
    gate = np.exp(-((r / radius) ** 2))
    progress = float(np.clip((d + p.axial_range) / (p.axial_range + entrance_depth), 0.0, 1.0))
    return float(lateral + p.axial_weight * gate * progress)


# --- configuration --------------------------------------------------------------------------------
@dataclass(frozen=True)
class LastMileConfig:
    image_size: int = IMAGE_SIZE  # px, square, per wrist camera
    # The fixed global camera's view as an observation too (`global`), e.g. a stage model's
    # (`StageModel.view`); None: not rendered (it costs a render of zoom x size px a step).
    global_view: GlobalView | None = None
    handoff: float = 0.04  # m: plug tip standoff from the port mouth along the port axis at reset
    plug_type: str | None = None  # "sfp", "sc" or None (either, with equal odds)
    policy_dt: float = 0.05  # s per env step
    max_steps: int = 200
    action_scale: tuple[float, float] = DEFAULT_ACTION_SCALE  # m, rad per step at |action| = 1
    grasp_noise: bool = True
    handoff_noise: float = 0.0005  # m: sigma of the lateral handoff error, per port-frame axis
    gains: ImpedanceGains = DEFAULT_GAINS
    settle_s: float = 0.2  # s held at the handoff before the F/T tare
    step_cost: float = 0.05  # c in Phi(s') - Phi(s) - c
    success_bonus: float = 75.0  # insertion event in the target port
    wrong_port_bonus: float = -12.0  # insertion event in another port of the same type
    funnel: FunnelParams = FunnelParams()

    def __post_init__(self) -> None:
        if int(self.image_size) != self.image_size or self.image_size < 8:
            raise ValueError(f"LastMileConfig.image_size must be an integer >= 8 px, got {self.image_size!r}")
        if self.plug_type is not None and self.plug_type not in PLUG_TYPES:
            raise ValueError(
                f"LastMileConfig.plug_type must be one of {PLUG_TYPES} or None, got {self.plug_type!r}"
            )
        for name in ("handoff", "handoff_noise", "settle_s", "step_cost"):
            v = getattr(self, name)
            if not np.isfinite(v) or v < 0:
                raise ValueError(f"LastMileConfig.{name} must be finite and >= 0, got {v!r}")
        if not np.isfinite(self.policy_dt) or self.policy_dt < 0.002:
            raise ValueError(
                f"LastMileConfig.policy_dt must be >= 0.002 s (one control cycle), got {self.policy_dt!r}"
            )
        if int(self.max_steps) != self.max_steps or self.max_steps < 1:
            raise ValueError(f"LastMileConfig.max_steps must be an integer >= 1, got {self.max_steps!r}")
        scale = np.asarray(self.action_scale, dtype=float)
        if scale.shape != (2,) or not np.all(np.isfinite(scale)) or np.any(scale <= 0):
            raise ValueError(
                f"LastMileConfig.action_scale must be (metres, radians) per step, both > 0, got {self.action_scale!r}"
            )


def handoff_tcp_target(cell: Workcell, handoff: float, lateral: NDArray[np.float64] | None = None) -> Mat4:
    """World TCP pose that puts the true plug tip on the port axis `handoff` before the mouth, offset by
    `lateral` (x, y in the port frame). Same pose as `PrivilegedTeacher.tcp_goal(cell, -handoff, lateral)`
    (`insertkit.geometry_ctrl.teacher`); both are `standoff_tcp_target`."""
    dx, dy = (0.0, 0.0) if lateral is None else (float(lateral[0]), float(lateral[1]))
    return standoff_tcp_target(
        cell.port().world_T_port, cell.tcp_T_tip_true, cell.entrance_depth(), handoff, (dx, dy)
    )


# --- environment ----------------------------------------------------------------------------------
def _space(field: ObservationField, image_size: int) -> spaces.Space:
    """The gymnasium space of one observation entry of the policy API."""
    if field.categories:
        return spaces.Discrete(field.categories)
    dtype, shape = np.dtype(field.dtype), field.shape_for(image_size)
    # Bounds as full arrays: the API gives a scalar or one value per element, Box wants either as a shape.
    low, high = (np.broadcast_to(np.asarray(b, dtype), shape).copy() for b in (field.low, field.high))
    return spaces.Box(low, high, shape, dtype)


class LastMileEnv(gym.Env):
    """Last-mile insertion from a mouth-relative handoff. See the module docstring."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": 20}  # noqa: RUF012  (gymnasium's convention)

    def __init__(
        self, config: LastMileConfig | None = None, render_mode: str | None = None, **overrides: Any
    ) -> None:
        cfg = config or LastMileConfig()
        if overrides:
            known = {f.name for f in dataclasses.fields(LastMileConfig)}
            unknown = sorted(set(overrides) - known)
            if unknown:
                raise TypeError(f"unknown LastMileConfig field(s) {unknown}; known: {sorted(known)}")
            cfg = dataclasses.replace(cfg, **overrides)
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(
                f"render_mode {render_mode!r} is not supported; use one of {self.metadata['render_modes']}"
            )
        self.config = cfg
        self.render_mode = render_mode
        self.metadata = {**type(self).metadata, "render_fps": round(1.0 / cfg.policy_dt)}
        n = int(cfg.image_size)
        fields = {k: _space(f, n) for k, f in OBSERVATION_FIELDS.items()}
        if cfg.global_view is not None:
            g = int(cfg.global_view.size)
            fields[GLOBAL_OBSERVATION] = spaces.Box(0, 255, (g, g, 3), np.uint8)
        self.observation_space = spaces.Dict(fields)
        self.action_space = spaces.Box(-1.0, 1.0, (6,), np.float32)
        self._world_options = WorldOptions(camera_scale=n / 1024, overview_size=(n, n))
        self._cell: Workcell | None = None
        self._target: Mat4 | None = None
        self._phi = 0.0
        self._steps = 0
        self._inject_ft_nan = False
        self._aborted: str | None = None
        self._last_obs: dict[str, Any] | None = None
        self._last_info: dict[str, Any] = {}
        self._handoff_lateral = np.zeros(2)
        self._placed_tcp_T_tip = np.eye(4)
        self._start_standoff = cfg.handoff

    # --- gymnasium API ----------------------------------------------------------------------------
    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[dict[str, Any], dict[str, Any]]:
        super().reset(seed=seed)
        options = dict(options or {})
        unknown = sorted(set(options) - set(RESET_OPTIONS))
        if unknown:
            raise ValueError(f"unknown reset option(s) {unknown}; known: {list(RESET_OPTIONS)}")
        given: Trial | None = options.get("trial")
        if given is not None and not isinstance(given, Trial):
            raise TypeError(
                f"options['trial'] must be an insertkit.board.config.Trial, got {type(given).__name__}"
            )
        self._inject_ft_nan = bool(options.get("inject_ft_nan", False))
        start = options.get("start") or StartOffset()
        if not isinstance(start, StartOffset):
            raise TypeError(
                f"options['start'] must be an insertkit.sim.env.StartOffset, got {type(start).__name__}"
            )
        self._close_cell()
        cfg, rng = self.config, self.np_random
        last_error: Exception | None = None
        for _ in range(1 if given is not None else HANDOFF_ATTEMPTS):
            trial = given if given is not None else random_trial(rng, cfg.plug_type)
            cell_seed = int(rng.integers(2**31))
            lateral = rng.normal(0.0, cfg.handoff_noise, 2) if cfg.handoff_noise > 0 else np.zeros(2)
            if start.lateral is not None:
                lateral = np.asarray(start.lateral, float)
            cell = Workcell(
                trial,
                cell_seed,
                self._world_options,
                grasp_noise=cfg.grasp_noise,
                grasp_offset=start.grasp_offset,
            )
            try:
                self._place_at_handoff(cell, lateral, start)
            except HandoffUnreachableError as e:
                cell.close()
                last_error = e
                continue
            self._cell, self._handoff_lateral = cell, lateral
            break
        else:
            raise HandoffUnreachableError(
                f"no reachable handoff pose after {1 if given is not None else HANDOFF_ATTEMPTS} trial(s): {last_error}"
            )
        self._target = WORLD_T_ROBOT_BASE @ self._cell.interp.current
        self._start_standoff = cfg.handoff if start.standoff is None else float(start.standoff)
        if start.press > 0:
            self._press(start.press)
        self._steps = 0
        self._aborted = None
        obs, info = self._observe()
        self._phi = info["potential"]
        self._last_obs, self._last_info = obs, info
        return obs, info

    def step(self, action: ArrayLike) -> tuple[dict[str, Any], float, bool, bool, dict[str, Any]]:
        cell, cfg = self._cell, self.config
        if cell is None or self._target is None:
            raise RuntimeError("call reset() before step()")
        if self._aborted is not None:
            raise RuntimeError(f"the episode was aborted ({self._aborted}); call reset()")
        a = np.asarray(action, dtype=float).reshape(6)
        if not np.all(np.isfinite(a)):
            raise ValueError(f"action must be 6 finite values in [-1, 1], got {a.tolist()}")
        a = np.clip(a, -1.0, 1.0)
        lin, rot = cfg.action_scale
        self._target = self._target @ make_T(so3_exp(rot * a[3:]), lin * a[:3])
        try:
            cell.move(self._target, cfg.gains, cfg.policy_dt)
        except SimulationUnstableError as e:
            self._aborted = str(e)
            info = {**self._last_info, "aborted": self._aborted}
            return cast(dict[str, Any], self._copy_obs(self._last_obs)), -cfg.step_cost, False, True, info
        self._steps += 1
        obs, info = self._observe()
        phi = info["potential"]
        reward = phi - self._phi - cfg.step_cost
        self._phi = phi
        terminated = cell.event is not None
        if info["insertion"] == "correct":
            reward += cfg.success_bonus
        elif info["insertion"] == "wrong":
            reward += cfg.wrong_port_bonus
        truncated = not terminated and self._steps >= cfg.max_steps
        self._last_obs, self._last_info = obs, info
        return obs, float(reward), terminated, truncated, info

    def render(self) -> NDArray[np.uint8] | None:
        if self.render_mode != "rgb_array":
            return None
        if self._last_obs is not None:
            return self._last_obs["images"][CAMERAS.index("center")].copy()
        if self._cell is None:
            raise RuntimeError("call reset() before render()")
        n = self.config.image_size
        return self._cell.render("center", n, n)

    def close(self) -> None:
        self._close_cell()
        super().close()

    # --- privileged access (training harnesses and diagnostics; never part of an observation) -----
    @property
    def cell(self) -> Workcell | None:
        """The live workcell of the current episode (ground truth: reward labelling, training-time
        experts, diagnostics)."""
        return self._cell

    @property
    def placed_tcp_T_tip(self) -> Mat4 | None:
        """The grasp the arm was placed by: the true one, less a start's `grasp_offset` (what an in-hand
        estimate that does not know the misorientation believes)."""
        return None if self._cell is None else self._placed_tcp_T_tip.copy()

    @property
    def start_standoff(self) -> float:
        """The commanded tip-to-mouth standoff along the true axis at the episode's start (m)."""
        return self._start_standoff

    @property
    def commanded_world_T_tcp(self) -> Mat4 | None:
        """The commanded TCP target the next action is a delta of."""
        return None if self._target is None else self._target.copy()

    # --- internals --------------------------------------------------------------------------------
    def _close_cell(self) -> None:
        if self._cell is not None:
            self._cell.close()
        self._cell, self._target, self._last_obs = None, None, None

    def _place_at_handoff(
        self, cell: Workcell, lateral: NDArray[np.float64], start: StartOffset | None = None
    ) -> None:
        """Teleport the arm to the handoff joints and hold them there: `Workcell.reset()` puts the arm at
        `home_q`, resets the controller, the interpolator (holding that pose), events and trace, settles
        and tares, so the handoff joints become this cell's home."""
        start = start or StartOffset()
        standoff = self.config.handoff if start.standoff is None else float(start.standoff)
        self._placed_tcp_T_tip = cell.tcp_T_tip_true.copy()
        if start.grasp_offset is not None:
            self._placed_tcp_T_tip = cell.tcp_T_tip_true @ inv(start.grasp_offset)
        dx, dy = float(lateral[0]), float(lateral[1])
        target = standoff_tcp_target(
            cell.port().world_T_port, self._placed_tcp_T_tip, cell.entrance_depth(), standoff, (dx, dy)
        )
        try:
            q = cell.kin.ik(inv(WORLD_T_ROBOT_BASE) @ target, cell.home_q)
        except ValueError as e:
            raise HandoffUnreachableError(str(e)) from e
        lo, hi = cell.model.jnt_range[:6, 0], cell.model.jnt_range[:6, 1]
        limited = cell.model.jnt_limited[:6].astype(bool)
        if np.any(limited & ((q < lo) | (q > hi))):
            raise HandoffUnreachableError(
                f"IK solution {np.round(q, 3).tolist()} is outside the joint limits"
            )
        cell.home_q = q
        cell.reset(settle_s=self.config.settle_s)

    def _press(self, press: float, duration: float = 0.4, hold: float = 0.2) -> None:
        """Drive the command from the placed standoff to `press` past the mouth plane along the true port
        axis (F/T tared before, so it reads the contact), then hold."""
        cell = self._cell
        assert cell is not None and self._target is not None  # placed at the handoff
        axis = cell.port().world_T_port[:3, 2]
        start = self._target.copy()
        n = max(1, round(duration / self.config.policy_dt))
        for k in range(1, n + 1):
            target = start.copy()
            target[:3, 3] += axis * (self._start_standoff + press) * k / n
            cell.move(target, self.config.gains, self.config.policy_dt)
        cell.run(hold)
        self._target = target
        self._start_standoff = -press

    def _insertion(self) -> str:
        assert self._cell is not None  # after reset()
        return insertion_of(self._cell.event, self._cell.task).value

    def _observe(self) -> tuple[dict[str, Any], dict[str, Any]]:
        # The observation is read through the cell seen as a real one: any ground truth it touched would
        # raise OracleAccessError here, in every episode, not only in a test.
        obs, fault = self._observation(robot_view(self._cell))
        return obs, self._info(fault)

    def _observation(self, cell: RobotIO) -> tuple[dict[str, Any], bool]:
        n = self.config.image_size
        images = np.stack([cell.render(c, n, n) for c in CAMERAS]).astype(np.uint8)
        ft = cell.ft_tared()
        if self._inject_ft_nan:
            ft = np.full(6, np.nan)
        state, fault = state_observation(ft, cell.world_T_tcp(), cell.tcp_twist_world(), cell.plug_type)
        obs = {"images": images, **state}
        if self.config.global_view is not None:
            obs[GLOBAL_OBSERVATION] = render_global(cell, state["tcp_pose"], self.config.global_view)
        return obs, fault

    def _info(self, fault: bool) -> dict[str, Any]:
        """The privileged labels of the step (reward, termination, diagnostics): the cell's Oracle."""
        cell = self._cell
        assert cell is not None  # after reset()
        tip_in_port = cell.tip_in_port()
        E = cell.entrance_depth()
        info: dict[str, Any] = {
            "tip_in_port": tip_in_port,
            "lateral_error_m": float(np.hypot(tip_in_port[0, 3], tip_in_port[1, 3])),
            "depth_m": float(tip_in_port[2, 3] + E),
            "insertion": self._insertion(),
            "offlimit_contacts": len(cell.offlimit_contacts),
            "potential": funnel_potential(tip_in_port, E, self.config.funnel),
            "plug_type": cell.plug_type,
            "handoff_lateral_m": self._handoff_lateral.copy(),
            "step": self._steps,
            "time_s": cell.time,
        }
        if fault:
            info["sensor_fault"] = "ft_nan"
        return info

    @staticmethod
    def _copy_obs(obs: dict[str, Any] | None) -> dict[str, Any] | None:
        return None if obs is None else {k: np.copy(v) for k, v in obs.items()}


def register_envs() -> None:
    """Register `insertkit/LastMile-v0` with gymnasium (idempotent). Keyword arguments of
    `gymnasium.make` go to `LastMileEnv`: `config=LastMileConfig(...)` and/or single config fields."""
    if ENV_ID not in gym.registry:
        gym.register(id=ENV_ID, entry_point="insertkit.sim.env:LastMileEnv")


register_envs()
