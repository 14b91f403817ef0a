"""`search`: the classical force-guided finish, the way industrial insertion is done.

From the handoff it descends on the estimated port axis (fast in free space, slow over the last
millimetres before the mouth). The tared F/T sensor and the measured TCP pose tell it what happened:

- **contact without progress at the mouth** (the axial force rises while the tip stays at the rim): keep
  a constant, small press force along the axis and move the tip on an Archimedean spiral in the port
  plane (pitch well under the clearance, so no hole is skipped) until the plug drops in: the measured
  tip advances along the axis by more than `entry_drop`. The spiral stops at `max_radius`, far short of a
  neighbouring port (23 mm on a NIC card, 41 mm between SC ports), so it cannot find the wrong port.
  If the plug catches on a lead-in without going in (sinks `engage_drop` but not `entry_drop` for
  `engage_time`), the misalignment is a tilt the spiral cannot fix, and the tilt search takes over.
- **inside the port**, the cage walls decide where the plug goes: the commanded orientation follows the
  measured one (rate `follow_gain`), and so does the lateral position while the plug pushes against
  something, so a residual tilt is not pressed against the walls (mujoco_notes: rotational stiffness and
  press force are what jam a plug). In free sliding the lateral command stays on the estimated axis.
  With a good in-hand estimate, `follow_gain=0` is faster: the SFP face is pressed flat on the estimated
  axis instead of resting a fraction of a degree off until the seat tilt search (staged with the
  learned tracker 99 instead of 98 of 100; in the last-mile env's 13 s, 46 instead of 35 of 50). With
  the nominal grasp (about 2 mm / 2 deg off) the following is what gets tilted plugs in: 80 of 100
  with 0 against 96 with 0.3 (docs/episode.md).
- **stuck inside short of the seat**: a tilt search (a small conical wobble of the plug axis while
  pressing), then a short back-off and a retry.
- **at the seat**: press gently and hold for the 1 s touch event. The SFP senses on one half of its
  face only, so a face that sits a fraction of a degree tilted never fires: after `seat_wait` the face
  is held on the estimated axis, then tilted `seat_tilt` toward each side in turn, `seat_tilt_hold` each.
  A stall at the same depth `jam_repeats` times also counts as the seat (the estimate of the plug along
  its axis can be millimetres off).

Every press is force-limited: the axial overshoot of the commanded target is `press_force / K`, and the
executor caps the wrench per axis at 10 N whatever is commanded. The force along the insertion axis is
read as `-f . u`, with `f` the tared force in the sensor frame (TCP axes) and `u` the estimated plug axis
in the TCP frame (positive when something pushes the plug back).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from insertkit.api import Handoff, ImpedanceGains, LastMileAction, Task
from insertkit.geometry_ctrl.actions import delta_action
from insertkit.geometry_ctrl.standoff import DescentProfile, axis_offset
from insertkit.transforms import Mat4, inv, pose7_to_T, so3_exp, so3_log, translation


@dataclass(frozen=True)
class SearchConfig:
    profile: DescentProfile = DescentProfile(free_speed=0.03, insert_speed=0.012)
    contact_force: float = 2.5  # N along the axis that counts as contact
    stall_lag: float = 0.0025  # m the measured tip may trail the command before it counts as stalled
    press_force: float = 4.0  # N along the axis while searching
    seat_press_force: float = 3.0  # N at the seat while waiting for the touch event
    entry_drop: float = 0.0012  # m the tip must advance past the contact height to count as entered
    spiral_pitch: float = 0.0006  # m of radius per turn (under the SFP capture window, 0.75 x 1.0 mm)
    spiral_speed: float = 0.012  # m/s along the spiral
    max_radius: float = 0.005  # m: give up (re-centre) past this radius
    engage_drop: float = 0.0004  # m below the contact height that means "caught on the lead-in"
    engage_time: float = 0.3  # s caught before the spiral stops and a tilt search starts
    seat_zone: float = 0.004  # m before the estimated seat where a stall means "at the bottom"
    inside_margin: float = 0.005  # m past the estimated mouth that counts as inside without a search
    follow_gain: float = 0.3  # per step, inside the port: command follows the measured lateral/tilt
    wobble_angle: float = np.deg2rad(1.5)  # rad, tilt search
    wobble_rate: float = 1.5  # Hz
    wobble_time: float = 2.0  # s before backing off
    backoff: float = 0.002  # m
    seat_wait: float = 1.6  # s at the seat without an event before the seat tilt search
    seat_tilt: float = np.deg2rad(1.2)  # rad: the plug face is tilted this way and that at the seat
    seat_tilt_hold: float = 1.5  # s per tilt direction (the touch event needs 1 s of contact)
    jam_repeats: int = 2  # stalls at the same depth (within entry_drop) that mean "this is the seat"
    gains: ImpedanceGains = ImpedanceGains.uniform(800.0, 12.0, 110.0, 1.0)


class SpiralSearch:
    """Force-guided descent with spiral and tilt search; see the module docstring."""

    name = "search"

    def __init__(self, config: SearchConfig | None = None, **overrides: Any) -> None:
        self.config = dataclasses.replace(config or SearchConfig(), **overrides)
        self.log: list[tuple[float, str]] = []  # (policy time s, state entered)

    # --- the interface ----------------------------------------------------------------------------
    def reset(self, task: Task, handoff: Handoff) -> None:
        self.handoff = h = handoff
        self._cmd = np.asarray(h.world_T_tcp, float).copy()
        self._port = np.asarray(h.world_T_port, float)
        self._tip = np.asarray(h.tcp_T_tip, float)
        self._u = self._tip[:3, 2].copy()  # insertion axis in the TCP frame
        self._E = float(h.entrance_depth)
        self._k_axial = float(min(self.config.gains.stiffness[:3]))  # the press overshoot uses this
        self.t = 0.0
        self.log = []
        # Commanded tip pose relative to the estimated port axis: standoff, lateral offset, tilt.
        self.s_cmd = float(h.standoff)
        self.lat = np.zeros(2)
        self.tilt = np.zeros(3)  # rotation vector of the commanded tip in the port frame
        self.centre = np.zeros(2)  # spiral centre
        self.entered = False  # the spiral found the hole, or the tip is well past the mouth
        self._jams: list[float] = []  # standoffs of the stalls inside the port
        self._enter("descend")

    def act(self, obs: Mapping[str, Any]) -> LastMileAction:
        c, dt = self.config, self.handoff.policy_dt
        meas = self._measure(obs)
        f_axial = -float(np.dot(np.asarray(obs["ft"][:3], float), self._u))
        state = self.state
        t_in = self.t - self._t_state
        if state == "descend":
            self._descend(meas, f_axial, dt)
        elif state == "spiral":
            self._spiral(meas, dt)
        elif state == "seat":
            self._press(meas, c.seat_press_force)
            if t_in > c.seat_wait:
                self._enter("seat_tilt", meas)
        elif state == "seat_tilt":
            # Hold the face on the estimated axis, then tilted about the port's y and x axes, each
            # both ways, in turn, so whichever half of the face senses comes down on the plate for
            # longer than the 1 s hold.
            self._press(meas, c.seat_press_force)
            k = int(t_in // c.seat_tilt_hold) % 5
            if k == 0:
                self.tilt[:] = 0.0
            else:
                pattern = np.array([(0, 1), (-1, 0), (0, -1), (1, 0)][k - 1], float)
                self.tilt[:2] = self._base_tilt[:2] + c.seat_tilt * pattern
        elif state == "wobble":
            self._wobble(meas, t_in)
        elif state == "backoff":
            self.s_cmd = min(self.s_cmd + c.profile.insert_speed * dt, self._backoff_to)
            if self.s_cmd >= self._backoff_to:
                self._enter("descend")
        if self.entered and state in ("descend", "seat", "wobble", "seat_tilt"):
            self._follow(meas, lateral=f_axial > c.contact_force)
        self.t += dt
        action, self._cmd = delta_action(self._cmd, self._desired(), self.handoff.action_scale)
        return LastMileAction(action, c.gains)

    def sync_command(self, world_T_cmd: Mat4) -> None:
        """Another policy executed this command instead of ours (the search as a DAgger teacher in
        shadow): the next action is taken from it, so it labels the state the learner is in. While
        spiralling, the spiral's phase is also taken from where that command is, so the label is the next
        step of the spiral from there, not a jump to where our own open-loop phase has got to."""
        self._cmd = np.asarray(world_T_cmd, float).copy()
        if self.state != "spiral":
            return
        port_T_tip = inv(self._port) @ self._cmd @ self._tip
        d = port_T_tip[:2, 3] - self.centre
        b = self.config.spiral_pitch / (2 * np.pi)
        phi = float(np.arctan2(d[1], d[0])) % (2 * np.pi)
        turns = max(0, round((float(np.hypot(*d)) / b - phi) / (2 * np.pi)))  # the winding it is nearest
        self._theta = phi + 2 * np.pi * turns
        r = b * self._theta
        self.lat = self.centre + r * np.array([np.cos(self._theta), np.sin(self._theta)])

    # --- states -----------------------------------------------------------------------------------
    def _enter(self, state: str, meas: _Measured | None = None) -> None:
        self.state = state
        self._t_state = self.t
        self._state_standoff = meas.standoff if meas is not None else self.s_cmd
        self._base_tilt = self.tilt.copy()  # wobble and seat tilts are relative to this
        self.log.append((round(self.t, 3), state))

    def _descend(self, meas: _Measured, f_axial: float, dt: float) -> None:
        c = self.config
        stalled = f_axial > c.contact_force and meas.standoff - self.s_cmd > c.stall_lag
        if not stalled:
            speed = c.profile.speed(min(self.s_cmd, meas.standoff), self._E)
            self.s_cmd = max(self.s_cmd - speed * dt, -(self._E + c.backoff + 0.01))
            if meas.standoff < -c.inside_margin:
                self.entered = True
            return
        same = [j for j in self._jams if abs(j - meas.standoff) < c.entry_drop]
        if self.entered:
            self._jams.append(meas.standoff)
        if meas.standoff + self._E < c.seat_zone or (len(same) + 1 >= c.jam_repeats > 0 and self.entered):
            # Within a few mm of the estimated seat, or stuck at the same depth again after a tilt
            # search and a back-off: the plug-pose estimate is off along the axis and this is the seat.
            self._enter("seat", meas)
        elif self.entered:
            self._enter("wobble", meas)
        else:
            self._contact_standoff = meas.standoff
            self.centre = self.lat.copy()
            self._theta = 0.0
            self._engaged_steps = 0
            self._enter("spiral", meas)
        self._press(meas, c.press_force)

    def _spiral(self, meas: _Measured, dt: float) -> None:
        c = self.config
        if meas.standoff < self._contact_standoff - c.entry_drop:  # dropped into the hole
            self.entered = True
            self._enter("descend", meas)
            return
        self._press(meas, c.press_force)
        self._contact_standoff = max(self._contact_standoff, meas.standoff)
        # Caught on a lead-in but not going in (a tilt the spiral cannot fix, e.g. an SC plug more
        # than its 2.6 deg off): stop moving sideways and search in tilt instead.
        engaged = meas.standoff < self._contact_standoff - c.engage_drop
        self._engaged_steps = self._engaged_steps + 1 if engaged else 0
        if self._engaged_steps * dt >= c.engage_time:
            self.entered = True
            self._enter("wobble", meas)
            return
        # Archimedean spiral r = b theta, b = pitch / 2 pi; advance theta at constant path speed.
        b = c.spiral_pitch / (2 * np.pi)
        r = b * self._theta
        self._theta += c.spiral_speed * dt / max(np.hypot(r, b), 1e-6)
        r = b * self._theta
        if r > c.max_radius:
            self._theta = 0.0
            r = 0.0
        self.lat = self.centre + r * np.array([np.cos(self._theta), np.sin(self._theta)])

    def _wobble(self, meas: _Measured, t_in: float) -> None:
        c = self.config
        if meas.standoff < self._state_standoff - c.entry_drop:  # it moved on: descend again
            self.tilt[:] = self._base_tilt
            self._enter("descend", meas)
            return
        self._press(meas, c.press_force)
        if meas.standoff + self._E < c.seat_zone:
            self._enter("seat", meas)
            return
        phase = 2 * np.pi * c.wobble_rate * t_in
        self.tilt[:2] = self._base_tilt[:2] + c.wobble_angle * np.array([np.cos(phase), np.sin(phase)])
        if t_in > c.wobble_time:
            self.tilt[:] = self._base_tilt
            self._backoff_to = meas.standoff + c.backoff
            self._enter("backoff", meas)

    def _press(self, meas: _Measured, force: float) -> None:
        """Command the axial target `force / K` past where the tip is now."""
        self.s_cmd = meas.standoff - force / self._k_axial

    def _follow(self, meas: _Measured, lateral: bool) -> None:
        """Inside the port, let the walls set the tilt of the command, and its lateral position while
        the plug pushes against something (in free sliding a small bias would walk it to a wall)."""
        g = self.config.follow_gain
        if lateral:
            self.lat += g * (meas.lateral - self.lat)
        if self.state not in ("wobble", "seat_tilt"):
            self.tilt += g * (meas.tilt - self.tilt)

    # --- geometry ---------------------------------------------------------------------------------
    def _measure(self, obs: Mapping[str, Any]) -> _Measured:
        world_T_tcp = pose7_to_T(obs["tcp_pose"])
        world_T_tip = world_T_tcp @ self._tip
        off = axis_offset(world_T_tip, self._port, self._E)
        port_T_tip = inv(self._port) @ world_T_tip
        return _Measured(off.standoff, off.lateral, so3_log(port_T_tip[:3, :3]))

    def _desired(self) -> Mat4:
        port_T_tip = translation(self.lat[0], self.lat[1], -self._E - self.s_cmd)
        port_T_tip[:3, :3] = so3_exp(self.tilt)
        return self._port @ port_T_tip @ inv(self._tip)


@dataclass(frozen=True)
class _Measured:
    standoff: float  # m, estimated from the measured TCP pose and the plug-in-hand estimate
    lateral: np.ndarray  # (x, y) m in the estimated port frame
    tilt: np.ndarray  # rotation vector of the tip in the estimated port frame
