"""The standoff planner: where the TCP must be so the plug tip sits on the port axis a chosen distance
before the mouth, how to get there without touching the board, and the compliant descent on the axis.

Frames (design.md): the port frame has its origin where the tip sits when fully seated and +z along the
insertion direction; the mouth is the port frame moved back (-z) by the entrance depth E; the tip frame
has its origin on the plug's front face and +z forward. A seated plug has tip frame == port frame, so
"aligned on the axis at standoff s" means world_T_tip = world_T_port @ translation(0, 0, -E - s).
A negative standoff is a depth past the mouth.

Everything here is a pure function of poses (4x4 `a_T_b`) and numbers: the caller supplies the estimated
port pose and the estimated plug-in-hand pose; nothing reads the simulator.

The approach keeps the plug above the board's tallest part while it moves sideways (the finger margin at
full depth is only millimetres, so every sideways motion happens high up), then comes down the port axis.
Both legs are one minimum-jerk profile each, and when the travel already ends on the axis the legs merge,
so the path length stays close to the straight distance and the jerk low (the challenge scores both).
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from insertkit.transforms import Mat4, inv, so3_exp, so3_log, translation


# --- the geometry of a standoff -------------------------------------------------------------------
def world_T_tip_on_axis(
    world_T_port: Mat4, entrance_depth: float, standoff: float, lateral: tuple[float, float] = (0.0, 0.0)
) -> Mat4:
    """Tip pose on the port axis `standoff` before the mouth (negative: past it), aligned with the port
    frame, optionally offset by `lateral` (x, y in the port frame)."""
    return np.asarray(world_T_port, float) @ translation(
        float(lateral[0]), float(lateral[1]), -float(entrance_depth) - float(standoff)
    )


def standoff_tcp_target(
    world_T_port: Mat4,
    tcp_T_tip: Mat4,
    entrance_depth: float,
    standoff: float,
    lateral: tuple[float, float] = (0.0, 0.0),
) -> Mat4:
    """The TCP pose that puts a plug held at `tcp_T_tip` on the port axis at `standoff` with the plug
    axis along the port axis (and the plug's x/y on the port's: SFP and SC are keyed)."""
    return world_T_tip_on_axis(world_T_port, entrance_depth, standoff, lateral) @ inv(
        np.asarray(tcp_T_tip, float)
    )


@dataclass(frozen=True)
class AxisOffset:
    """Where a tip is relative to a port axis: what a plan is tested against and what records report."""

    standoff: float  # m before the mouth along the port axis (negative: inside)
    lateral: NDArray[np.float64]  # (x, y) m in the port frame
    axis_angle: float  # rad between the tip's z axis and the port's z axis
    twist: float  # rad about the port axis (keying error)

    @property
    def lateral_norm(self) -> float:
        return float(np.hypot(*self.lateral))


def axis_offset(world_T_tip: Mat4, world_T_port: Mat4, entrance_depth: float) -> AxisOffset:
    """Decompose a tip pose into standoff, lateral offset and axis misalignment w.r.t. a port."""
    port_T_tip = inv(np.asarray(world_T_port, float)) @ np.asarray(world_T_tip, float)
    z = port_T_tip[:3, 2]
    x = port_T_tip[:3, 0]
    return AxisOffset(
        standoff=float(-port_T_tip[2, 3] - entrance_depth),
        lateral=port_T_tip[:2, 3].copy(),
        axis_angle=float(np.arccos(np.clip(z[2], -1.0, 1.0))),
        twist=float(np.arctan2(x[1], x[0])),
    )


def insertion_axis_in_tcp(tcp_T_tip: Mat4) -> NDArray[np.float64]:
    """The plug's forward axis in the TCP frame: the direction a descent moves the TCP in once aligned."""
    return np.asarray(tcp_T_tip, float)[:3, 2].copy()


# --- minimum-jerk motion --------------------------------------------------------------------------
def min_jerk(s: float) -> float:
    """10 s^3 - 15 s^4 + 6 s^5: zero velocity and acceleration at both ends."""
    s = min(1.0, max(0.0, float(s)))
    return s * s * s * (10.0 - 15.0 * s + 6.0 * s * s)


def interpolate_pose(a: Mat4, b: Mat4, s: float) -> Mat4:
    """Linear in position, geodesic in rotation."""
    T = np.eye(4)
    T[:3, 3] = (1.0 - s) * a[:3, 3] + s * b[:3, 3]
    T[:3, :3] = so3_exp(s * so3_log(b[:3, :3] @ a[:3, :3].T)) @ a[:3, :3]
    return T


def min_jerk_peak_jerk(distance: float, duration: float) -> float:
    """Peak |jerk| of a minimum-jerk move (60 D / T^3), m/s^3."""
    return 60.0 * abs(distance) / duration**3


@dataclass(frozen=True)
class Segment:
    """One minimum-jerk leg from pose `a` to pose `b` in `duration` seconds."""

    name: str
    a: Mat4
    b: Mat4
    duration: float

    def at(self, t: float) -> Mat4:
        return interpolate_pose(self.a, self.b, min_jerk(t / self.duration if self.duration > 0 else 1.0))

    @property
    def length(self) -> float:
        return float(np.linalg.norm(self.b[:3, 3] - self.a[:3, 3]))


@dataclass(frozen=True)
class ApproachConfig:
    clearance: float = 0.03  # m the tip keeps above the board's tallest part while it moves sideways
    approach_height: float = 0.03  # m above the mouth: the lowest point of the sideways leg
    travel_speed: float = 0.15  # m/s, mean over the sideways leg
    min_travel_time: float = 1.5  # s
    angular_speed: float = 0.8  # rad/s, mean, for the wrist re-orientation
    descent_speed: float = 0.05  # m/s, mean, on the axis down to the handoff standoff
    min_descent_time: float = 0.4  # s

    def __post_init__(self) -> None:
        for name in self.__dataclass_fields__:
            v = getattr(self, name)
            if not np.isfinite(v) or v < 0 or (v == 0 and name not in ("clearance", "approach_height")):
                raise ValueError(f"ApproachConfig.{name} must be a finite positive number, got {v!r}")


@dataclass(frozen=True)
class ApproachPlan:
    """The TCP path from the start pose to the handoff pose: minimum-jerk legs in sequence."""

    segments: tuple[Segment, ...]
    world_T_tcp_handoff: Mat4
    travel_height: float  # m above the mouth at which the sideways leg ends

    @property
    def duration(self) -> float:
        return float(sum(s.duration for s in self.segments))

    @property
    def path_length(self) -> float:
        """Length of the straight legs (a minimum-jerk leg traces its straight line)."""
        return float(sum(s.length for s in self.segments))

    def at(self, t: float) -> Mat4:
        for seg in self.segments:
            if t <= seg.duration:
                return seg.at(t)
            t -= seg.duration
        return self.segments[-1].b.copy() if self.segments else self.world_T_tcp_handoff.copy()

    def targets(self, dt: float) -> Iterator[tuple[str, Mat4]]:
        """(segment name, TCP target) every `dt` seconds, ending exactly on each leg's end pose."""
        for seg in self.segments:
            steps = max(1, int(np.ceil(seg.duration / dt - 1e-9)))
            for k in range(1, steps + 1):
                yield seg.name, seg.at(seg.duration * k / steps)


def _leg_duration(a: Mat4, b: Mat4, speed: float, min_time: float, angular_speed: float) -> float:
    dist = float(np.linalg.norm(b[:3, 3] - a[:3, 3]))
    angle = float(np.linalg.norm(so3_log(b[:3, :3] @ a[:3, :3].T)))
    return max(min_time, dist / speed, angle / angular_speed)


def plan_approach(
    world_T_tcp_start: Mat4,
    world_T_port: Mat4,
    tcp_T_tip: Mat4,
    entrance_depth: float,
    standoff: float,
    obstacle_top_z: float,
    config: ApproachConfig | None = None,
) -> ApproachPlan:
    """Plan start -> above the port (aligned, clear of the board) -> down the axis to `standoff`.

    The sideways leg ends on the port axis at `travel_height` above the mouth: at least
    `approach_height`, and high enough that the tip is `clearance` above `obstacle_top_z` (the world z
    of the tallest part of the board). Both ends of the sideways leg are above that plane and the leg is a
    straight line, so the whole leg is. If the handoff standoff is at or above the travel height the plan
    goes straight to the handoff pose in one leg. The wrist turns to align the plug during the sideways
    leg, so the descent is a pure translation along the axis.
    """
    c = config or ApproachConfig()
    port = np.asarray(world_T_port, float)
    start = np.asarray(world_T_tcp_start, float)
    mouth_z = float((port @ translation(0.0, 0.0, -entrance_depth))[2, 3])
    # Height above the mouth along the axis at which the tip clears the tallest part by `clearance`.
    axis_up = -port[:3, 2]
    rise_per_m = max(float(axis_up[2]), 1e-3)  # the axis is near vertical; guard a sideways port
    height = max(c.approach_height, (obstacle_top_z + c.clearance - mouth_z) / rise_per_m)
    handoff = standoff_tcp_target(port, tcp_T_tip, entrance_depth, standoff)
    if standoff >= height:
        dur = _leg_duration(start, handoff, c.travel_speed, c.min_travel_time, c.angular_speed)
        return ApproachPlan((Segment("approach", start, handoff, dur),), handoff, float(standoff))
    above = standoff_tcp_target(port, tcp_T_tip, entrance_depth, height)
    travel = Segment(
        "approach",
        start,
        above,
        _leg_duration(start, above, c.travel_speed, c.min_travel_time, c.angular_speed),
    )
    drop = height - standoff
    descent = Segment("descend", above, handoff, max(c.min_descent_time, drop / c.descent_speed))
    return ApproachPlan((travel, descent), handoff, float(height))


def plan_move(
    world_T_tcp_start: Mat4,
    world_T_tcp_goal: Mat4,
    config: ApproachConfig | None = None,
    name: str = "move",
    min_time: float | None = None,
) -> ApproachPlan:
    """One straight minimum-jerk leg between two TCP poses, timed by `config`'s travel and angular
    speeds (at least `min_time`, default `config.min_travel_time`). For short moves whose straight line
    is known to be clear: a look-around view at the start height, or a correction on the port axis
    below the travel height (which `plan_approach` would route back up over the board)."""
    c = config or ApproachConfig()
    a, b = np.asarray(world_T_tcp_start, float), np.asarray(world_T_tcp_goal, float)
    t_min = c.min_travel_time if min_time is None else float(min_time)
    seg = Segment(name, a, b, _leg_duration(a, b, c.travel_speed, t_min, c.angular_speed))
    return ApproachPlan((seg,), b.copy(), float("nan"))


# --- the compliant descent on the axis ------------------------------------------------------------
@dataclass(frozen=True)
class DescentProfile:
    """Speed along the axis as a function of the (estimated) standoff: fast in free space, slow over the
    last millimetres before the mouth and inside, where the bottom contact sets the force peak
    (mujoco_notes: 10 mm/s gives 3-10 N over 20 ms, 50 mm/s over 100 N)."""

    free_speed: float = 0.03  # m/s while the tip is more than `slow_zone` before the mouth
    insert_speed: float = 0.010  # m/s from `slow_zone` before the mouth to the bottom
    slow_zone: float = 0.004  # m before the mouth
    bottom_speed: float = 0.006  # m/s over the last `bottom_zone` before the seat
    bottom_zone: float = 0.004  # m before the seated depth

    def speed(self, standoff: float, entrance_depth: float) -> float:
        depth_left = entrance_depth + standoff  # m to the seat
        if depth_left < self.bottom_zone:
            return self.bottom_speed
        if standoff > self.slow_zone:
            return self.free_speed
        return self.insert_speed


def descent_standoffs(
    start_standoff: float, final_standoff: float, entrance_depth: float, dt: float, profile: DescentProfile
) -> list[float]:
    """The standoff sequence of a descent from `start_standoff` to `final_standoff` (< start), one value
    per `dt`, following `profile`. The last value is exactly `final_standoff`."""
    out: list[float] = []
    s = float(start_standoff)
    while s > final_standoff:
        s = max(final_standoff, s - profile.speed(s, entrance_depth) * dt)
        out.append(s)
    return out
