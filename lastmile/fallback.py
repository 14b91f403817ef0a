"""`fallback`: one last-mile policy, and another from where it stalls.

A learned finish is fast where it works and, where it does not, stays stuck until the time cap (a partial
insertion short of the seat, or a plug pressed on the face). `Fallback` runs `first` (by default the
learned `residual_sac` actor of `path`) and hands over to `then` (by default `search`) when the measured tip
has not advanced `stall_distance` along the estimated port axis for `stall_time` seconds, or after
`first_time` seconds in all (`first_options`, `then_options`: each part's constructor options, e.g.
`first=search first_options={"follow_gain": 0}`). A seated plug is frozen by the insertion event, which
ends the episode before any stall counts; a plug held 2 s at the seat without the event (the SFP's
orientation-keyed plate) is a stall, and `search`'s seat tilt search is what seats it. It is the
deployment side of the automatic takeover the learner trains with, and it reads deploy inputs only: the
measured TCP pose and the handoff's estimates.

`then` starts from where the arm is: its handoff is the original one with the commanded target the
executor holds (the executed deltas integrated the way the executor does) and the standoff measured there,
so its first command continues the current one instead of jumping back to the handoff pose.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from typing import Any

import numpy as np

from insertkit.api import Handoff, Task, parse_action
from insertkit.errors import InsertkitError
from insertkit.geometry_ctrl.actions import apply_delta
from insertkit.geometry_ctrl.standoff import axis_offset
from insertkit.transforms import pose7_to_T


class FallbackConfigError(InsertkitError, ValueError):
    """A fallback option out of range, or a policy named for both parts."""


class StallClock:
    """Whether the measured tip has stopped advancing: no `distance` (m) of progress along the handoff's
    estimated port axis for `time` seconds of policy time. Reads deploy inputs only (the observation's
    measured TCP pose and the handoff's estimates). The fallback's switch, and the trainer's stall-triggered
    takeover (`lastmile.training.rollout`), so training hands over where deployment would."""

    def __init__(self, handoff: Handoff, time: float = 2.0, distance: float = 0.0005) -> None:
        self.check(time, distance)
        self.handoff, self.time, self.distance = handoff, float(time), float(distance)
        self.best = np.inf  # deepest standoff so far (m; smaller is further in)
        self.t_progress = 0.0
        self.standoff = float(handoff.standoff)

    @staticmethod
    def check(time: float, distance: float) -> None:
        for field, value in (("stall_time", time), ("stall_distance", distance)):
            if not (np.isfinite(value) and value > 0):
                raise FallbackConfigError(f"fallback {field} must be finite and > 0, got {value!r}")

    def handoff_from(self, world_T_cmd: Any) -> Handoff:
        """The handoff as seen from now, for whoever takes over: the command held now and the standoff
        last measured, so its first command continues the current one."""
        return dataclasses.replace(
            self.handoff, world_T_tcp=np.asarray(world_T_cmd, float).copy(), standoff=self.standoff
        )

    def update(self, obs: Mapping[str, Any], t: float) -> bool:
        """Take the observation at policy time `t` (s); True when stalled."""
        world_T_tip = pose7_to_T(obs["tcp_pose"]) @ np.asarray(self.handoff.tcp_T_tip, float)
        h = self.handoff
        self.standoff = axis_offset(world_T_tip, h.world_T_port, h.entrance_depth).standoff
        if self.standoff < self.best - self.distance:
            self.best, self.t_progress = self.standoff, t
        return t - self.t_progress >= self.time - 1e-9  # policy times are multiples of policy_dt


class Fallback:
    """`first`, then `then` from where `first` stalls; see the module docstring."""

    name = "fallback"

    def __init__(
        self,
        first: Any = "residual_sac",
        then: Any = "search",
        path: str | None = None,
        stall_time: float = 2.0,
        stall_distance: float = 0.0005,
        first_time: float | None = None,
        first_options: dict[str, Any] | None = None,
        then_options: dict[str, Any] | None = None,
    ) -> None:
        StallClock.check(stall_time, stall_distance)
        if first_time is not None and not (np.isfinite(first_time) and first_time > 0):
            raise FallbackConfigError(
                f"fallback first_time must be finite and > 0 (or unset), got {first_time!r}"
            )
        self.first = _make(first, {**({"path": path} if path is not None else {}), **(first_options or {})})
        self.then = _make(then, dict(then_options or {}))
        self.stall_time, self.stall_distance = float(stall_time), float(stall_distance)
        self.first_time = None if first_time is None else float(first_time)
        # The labels of a privileged part (gt_pose reads the true port) are the chain's.
        self.privileged: tuple[str, ...] = tuple(getattr(self.first, "privileged", ())) + tuple(
            getattr(self.then, "privileged", ())
        )
        # The global camera's view a part reads (the executor renders it when named here).
        views = {
            v
            for v in (getattr(self.first, "global_view", None), getattr(self.then, "global_view", None))
            if v
        }
        if len(views) > 1:
            raise FallbackConfigError(f"fallback parts read different global views {sorted(map(str, views))}")
        self.global_view = views.pop() if views else None
        self._log: list[tuple[float, str]] = []
        self.switched_at: float | None = None

    def reset(self, task: Task, handoff: Handoff) -> None:
        self.task, self.handoff = task, handoff
        self.first.reset(task, handoff)
        self.active = self.first
        self.switched_at = None
        self.t, self._k = 0.0, 0
        self._cmd = np.asarray(handoff.world_T_tcp, float).copy()
        self._clock = StallClock(handoff, self.stall_time, self.stall_distance)
        self._log = [(0.0, f"first: {_name(self.first)}")]

    def set_port_truth(self, world_T_port: Any) -> None:
        """Forwarded to the parts that read it (gt_pose), the staged pipeline's privileged hand-over."""
        for part in (self.first, self.then):
            if hasattr(part, "set_port_truth"):
                part.set_port_truth(world_T_port)

    def act(self, obs: Mapping[str, Any]) -> Any:
        stalled = self._clock.update(obs, self.t)
        if self.first_time is not None and self.t >= self.first_time - 1e-9:
            stalled = True
        if self.active is self.first and stalled:
            self._switch()
        action = self.active.act(obs)
        a, _ = parse_action(action)
        self._cmd = apply_delta(self._cmd, a, self.handoff.action_scale)  # what the executor commands next
        self._k += 1
        self.t = self._k * self.handoff.policy_dt  # counted, not summed: 60 x 0.05 is 3.0 here
        return action

    @property
    def log(self) -> list[tuple[float, str]]:
        """(policy time s, what happened): the parts and the switch, then `then`'s own states (search's)
        on the chain's clock."""
        after = getattr(self.then, "log", None) if self.switched_at is not None else None
        return self._log + [(round(self.switched_at + t, 3), f"then {what}") for t, what in after or ()]

    # --- internals ----------------------------------------------------------------------------------
    def _switch(self) -> None:
        standoff = self._clock.standoff
        self.then.reset(self.task, self._clock.handoff_from(self._cmd))
        self.active = self.then
        self.switched_at = round(self.t, 3)
        self._log.append((self.switched_at, f"then: {_name(self.then)} at standoff {1e3 * standoff:.1f} mm"))


def _make(spec: Any, kwargs: dict[str, Any]) -> Any:
    """A policy from a registered name (with kwargs), or the policy object itself."""
    if not isinstance(spec, str):
        if kwargs:
            raise FallbackConfigError(
                "fallback path and *_options apply to a policy named by its registry name"
            )
        return spec
    if spec == Fallback.name:
        raise FallbackConfigError("fallback cannot chain itself; name two other last-mile policies")
    from insertkit.lastmile import registry

    return registry.create(spec, **kwargs)


def _name(policy: Any) -> str:
    return str(getattr(policy, "name", type(policy).__name__))


__all__ = ["Fallback", "FallbackConfigError", "StallClock"]
